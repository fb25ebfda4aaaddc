"""The modules of a campaign run, loaded once in a worker's forkserver (see ``warm``): the
orchestrator, the composed graph's node modules and what they import, and rclpy, which is
imported but not started (a fork must not inherit its threads)."""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'  # before numpy: a run is one core's work

import rclpy.executors  # noqa: E402, F401
import rclpy.node  # noqa: E402, F401

from aist_selfdiag.runtime import orchestrator, processes  # noqa: E402, F401
from aist_selfdiag.runtime.composed import NODE_CLASSES, node_class  # noqa: E402

for _name in NODE_CLASSES:
    node_class(_name)
