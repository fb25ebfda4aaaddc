#!/usr/bin/env python3
"""N seeds of a scenario: the spread of each estimate against its reported sigma."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.runtime.monte_carlo import main

if __name__ == '__main__':
    sys.exit(main())
