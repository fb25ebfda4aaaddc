#!/usr/bin/env python3
"""Run an aist_selfdiag scenario as a ROS 2 graph (see README)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.runtime.orchestrator import main

if __name__ == '__main__':
    sys.exit(main())
