# A node's readiness and message counts (published or, for the recorder, recorded).
string node
string state            # "ready" | "report"
string[] topics
uint64[] counts
