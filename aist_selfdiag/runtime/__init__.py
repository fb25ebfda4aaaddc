"""The runtime shell: parameters and their checks, scenarios, the graph table, the node
base and executor, the wire format, processes, the orchestrator, campaigns and the bench."""
