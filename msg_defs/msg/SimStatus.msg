# Progress of a node that drives or follows simulated time.
string node
uint32 seq              # last command seq acted upon
float64 sim_time        # s
string state            # "ready" | "running" | "reached"
uint64 steps            # control periods done (dynamics) or messages recorded (recorder)
