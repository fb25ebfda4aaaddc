"""The calibrators' compiled kernels (``_kernel.c``), or None without them.

``compiled`` is the extension module that `make venv` builds (setup.py), with the least
squares' covariance step, update and refresh (and the whole update with its refresh in
one call, ``fix``), its gyro step (``step``) and the paper method's anchor terms; lsq.py
and paper.py keep the numpy and Python forms of the same arithmetic, used when it is None
(not built, or AIST_SELFDIAG_KERNEL=0 in the environment, to compare) and checked against
it by test/test_calibration_kernel.py.
"""

from __future__ import annotations

import os
from types import ModuleType

compiled: ModuleType | None
try:
    from aist_selfdiag.onboard.calibration import _kernel as compiled
except ImportError:
    compiled = None
if os.environ.get('AIST_SELFDIAG_KERNEL', '1') == '0':
    compiled = None
