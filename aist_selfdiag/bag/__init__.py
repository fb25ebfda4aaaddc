"""Bag tools: the project's message types for rosbags, reading recorded bags for replay,
and reading a run's streams for the report."""
