"""The on-board software: what a spacecraft's flight software knows and does (DESIGN 4a).
Attitude control, the paper's calibration and least squares, noise estimation and removal,
self-diagnosis and fault detection. It knows the nominal parameters and the sensor
messages only, and imports nothing of the plant."""
