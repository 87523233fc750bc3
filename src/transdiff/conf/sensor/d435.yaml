# @package sensor
# an active stereo camera like the RealSense D435 (transdiff-generate sensor=d435): the glass-only model's
# failures, fewer surface hits on the glass, and the stereo camera's holes everywhere: the second imager's shadow
# beside nearer surfaces and in the frame's left band, matching failures in blobs. Set from the real fixture
# frame (D435 frame 153: 57% of its glass pixels without depth, 38% the background behind the glass, 5% a hit on
# the glass within 1 cm; 27% of the rest without depth); benchmarks/bench_domain_gap.py compares a set with it.
# The stereo model's own settings (baseline_m, dropout_*) are SensorConfig's defaults
stereo: true
# depth noise std 1.9 mm at 0.6 m (the fixture frame's two captures differ by 2 mm median)
noise_quadratic: 0.004
hole_fraction: [0.15, 0.5]
see_through_fraction: [0.4, 0.75]
