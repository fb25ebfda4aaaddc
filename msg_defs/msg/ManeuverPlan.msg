# What the attitude controller does during one scenario phase (orchestrator -> controller).
std_msgs/Header header  # stamp = phase start, simulation time
string phase            # phase name from the scenario file
uint32 phase_index
float64 t_start         # s, simulation time
float64 t_end           # s, simulation time
float64 start_delay_s   # hold this long after t_start before the first slew
Slew[] slews
bool apply_calibration  # the calibrator applies its estimate at t_start; the controller flies on it
