#!/usr/bin/env python3
"""A campaign: N seeds of a scenario (and a sweep), on Dask; the honesty of each sigma."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.runtime.campaign import main

if __name__ == '__main__':
    sys.exit(main())
