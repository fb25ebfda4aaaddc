# Orchestrator -> every node. Commands are numbered; nodes act on each seq once.
uint32 seq
string command          # "run_until" | "report" | "apply_calibration" | "shutdown"
float64 t_end           # s, simulation time, for run_until
