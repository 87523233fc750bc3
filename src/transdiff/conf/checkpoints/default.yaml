# Checkpoints of earlier stages that later ones load, set once for every model that needs them:
#   checkpoints.priors=<priors run>/checkpoints/<best>.ckpt       (model=cleargrasp, transdiff's refiner)
#   checkpoints.autoencoder=<autoencoder run>/checkpoints/<best>.ckpt   (model=transdiff)
priors: null
autoencoder: null
