# @package sensor
# generator 1.2's depth sensor: failures on the glass only (holes, see-through, noisy surface hits), a clean
# sensor elsewhere but for edge dropouts and noise (transdiff.synth.sensor.SensorConfig's defaults)
