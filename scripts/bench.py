#!/usr/bin/env python3
"""Benchmark the live graph (and replay): real-time factor, CPU and memory per node."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.runtime.bench import main

if __name__ == '__main__':
    sys.exit(main())
