# ClearGrasp's pipeline on ground-truth priors (mask, boundaries, normals of the dataset): the ceiling of
# the approach. Where a dataset has no boundary labels the surface is never cut; where normals are unknown
# there is no tangent term.
defaults:
  - cleargrasp
  - _self_
oracle: true
priors_checkpoint: null
