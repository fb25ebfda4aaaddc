# The maneuver segment in progress, published by the attitude controller at every control
# instant (and so also whenever the segment changes).
std_msgs/Header header  # stamp = the control instant, simulation time
string phase            # scenario phase name
uint32 phase_index
string segment          # "hold" or "slew"
uint32 segment_index    # counts segments within the phase
float64 t_start         # s, start of the segment (clipped to the phase start)
float64 t_end           # s, planned end of the segment (clipped to the phase end)
geometry_msgs/Vector3 axis_body  # slew axis in the body frame (zero while holding)
float64 angle_rad       # slew angle (0 while holding)
float64 rate_rad_s      # slew cruise rate (0 while holding)
