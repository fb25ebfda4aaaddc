# Gyro calibration estimate with 1-sigma uncertainties.
# Convention-free form: reading = measurement_matrix * omega_body + bias.
std_msgs/Header header
string method                     # "paper" or "lsq"
string source                     # "live" or the replayed bag
uint64 samples
uint32 intervals
float64[3] scale_factor_error     # dk_i (dimensionless)
float64[3] scale_factor_k         # K_i = 1 / (1 + dk_i)
float64[3] bias_rad_s
float64[6] misalignment_rad       # alpha_1, beta_1, alpha_2, beta_2, alpha_3, beta_3
float64[9] axes_body              # estimated sensitive axes e_i as rows, row-major
float64[9] measurement_matrix     # diag(1 + dk) * E, row-major
float64[3] sigma_scale_factor_error
float64[3] sigma_bias_rad_s
float64[6] sigma_misalignment_rad
bool applied                      # true once /fog/imu_calibrated uses this estimate
# States beyond the twelve (lsq; NaN when the method has none or the data did not observe
# them; a group held at its prior mean, not estimated, has sigma 0):
float64 time_offset_s                   # star-tracker stamp minus exposure mid-time, s
float64 sigma_time_offset_s
float64[3] asymmetric_scale_factor      # a_i = (k+_i - k-_i) / 2: reading_i + a_i |e_i.w|
float64[3] sigma_asymmetric_scale_factor
