#!/usr/bin/env python3
"""Gyro and star-tracker telemetry in CSV to a bag for run_all.py --replay (see README)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.bag.telemetry_csv import main

if __name__ == '__main__':
    sys.exit(main())
