# ClearGrasp: priors from a GeometryPriors checkpoint, raw depth deleted on the (dilated) predicted mask, then
# depth2depth's global optimisation. Nothing to train: transdiff-eval / transdiff-train only evaluate it.
#   make eval ARGS='model=cleargrasp checkpoints.priors=<run>/checkpoints/<file>.ckpt data.root=...'
_target_: transdiff.models.cleargrasp.ClearGraspBaseline
# a checkpoint of `transdiff-train experiment=priors` (required unless oracle)
priors_checkpoint: ${checkpoints.priors}
# true: ground-truth mask, boundaries and normals from the batch (model=cleargrasp_oracle)
oracle: false
mask_dilation_px: 2
# P(transparent) above which the raw depth is deleted (that region then grown by mask_dilation_px): a glass pixel
# left with the surface seen through it pulls the glass back, a pixel deleted in vain is filled from its normals.
# The published priors on the cpu set's val split (ClearGrasp-style, 314 glasses): 0.5, 0.3, 0.2, 0.1 give 2.14,
# 2.04, 1.97, 2.02 cm per glass (RMSE 0.0725, 0.0705, 0.0703, 0.0703); priors trained with the mask's Dice term
# 1.76 and 1.70 cm at 0.5 and 0.3 (README, "Which prior holds the glass back")
delete_threshold: 0.5
# floor of B = (1 - P(occlusion boundary))^3. At 0 a glass ringed by boundaries is cut off from the scene and its
# depth collapses. ClearGrasp's PNG floors B at 0.001, but its predicted P rarely nears 1 ((1 - 0.8)^3 = 0.008);
# with the hard 0/1 labels of the oracle, 0.01 keeps the glass coupled (see transdiff.models.cleargrasp)
min_boundary_weight: 0.01
# depth2depth's weights and solver: ClearGrasp's (-inertia_weight -smoothness_weight -tangent_weight), the defaults
# of transdiff.geometry.depth2depth.Depth2DepthConfig, stated here so that every run records them
inertia_weight: 1000.0
smoothness_weight: 0.001
tangent_weight: 1.0
solver: auto
# raw depths on the predicted glass in front of the dominant plane of the kept raw depth (the sensor's hits on the
# glass, not the table seen through it) stay as weak data (transdiff.geometry.support); null = ClearGrasp's rule
surface_hits:
  _target_: transdiff.geometry.support.SurfaceHitsConfig
  inlier_m: 0.01
  min_share: 0.2
  min_height_m: 0.01
  weight: 0.3
  outlier_m: 0.03
# the glass pixels nearest a predicted occluding outline take a round body's normals (perpendicular to the line of
# sight at the outline) and, within this many px of it, no occlusion cut on the glass's side, so the depth
# recedes where the glass turns away (transdiff.geometry.silhouette); 0: ClearGrasp's normals and cut (the
# oracle's true normals take none)
outline_band_px: 4
# the refined depth's uncertainty (transdiff.models.cleargrasp.refined_uncertainty): the energy's looseness from the
# lowest `uncertainty_modes` eigenmodes of its system (0: no uncertainty), in metres at `uncertainty_residual_std`
# (chosen on the cpu set's val split, where it ranked errors best against the mask's doubt), plus that doubt.
# 12 modes: on the tabletop-like cpu set's 200 test frames TransDiff's AUSE / random 0.670 (0.678 at 25 modes,
# 0.677 at 8), on the fixture frames 0.866 (0.879 at 25); the real D435 frame's uncertainty 0.26 s against 0.48 s
uncertainty_modes: 12
uncertainty_residual_std: 1000.0
# the energy's looseness is taken within this many px of the (dilated) predicted glass, given the rest (0: over
# every pixel without full data): the modes go to the glass, not to the holes an active stereo camera leaves all
# over a frame. 40 px, with the priors of the tabletop-like cpu set: the global optimization 1.4x faster on the real
# fixture frame and 1.6x on 10 test frames (1 thread), AUSE / random 0.955 -> 0.955 and 0.688 -> 0.693 (10 px:
# 2.3x and 1.5x faster, 0.949 and 0.711)
uncertainty_band_px: 40
