# Recursive mean and variance of the gyro channels (formula (11) of the reference paper).
std_msgs/Header header
uint64 samples
float64[3] mean_rad_s
float64[3] variance_rad2_s2
float64[3] sigma_rad_s
