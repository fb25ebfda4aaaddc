# The adaptive calibration phase's next turn, chosen on board (onboard.turn_planner) by the
# calibrator when the orchestrator asks (command "plan_turn" at the stamp's time).
std_msgs/Header header          # stamp = the decision's simulation time
string phase                    # scenario phase name
uint32 turn_index               # turns chosen before this one in the phase
string reason                   # chosen | thresholds_met | budget | max_turns
string turn                     # e.g. "+X", "-(1,1,1)"; "" when the phase ends
geometry_msgs/Vector3 axis_body # unit, body frame (the sense of the turn)
float64 angle_rad               # > 0
float64 rate_rad_s
float64 dwell_s
float64 duration_s              # slew plus dwell at the acceleration limit, s
string largest_name             # the parameter with the largest sigma / threshold now
float64 largest_ratio
string[] candidates             # each candidate turn predicted ...
string[] predicted_name         # ... the parameter then largest
float64[] predicted_ratio       # ... and its ratio
float64 cpu_s                   # CPU time of the decision, s
