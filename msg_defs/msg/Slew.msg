# One eigenaxis slew of a maneuver plan.
# kind: "axis"   rotate by angle_rad about axis (body frame, unit vector)
#       "return" rotate back to the attitude held at the start of the run
string kind
geometry_msgs/Vector3 axis
float64 angle_rad
float64 rate_rad_s      # cruise rate limit
float64 dwell_s         # hold after the slew before the next one
