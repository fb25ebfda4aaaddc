"""Every node of a run in one process (``run_all.py --single-process``).

The same node classes as in the separate processes, in one rclpy context and one wait
set. The graph topics published by a node of the process are handed to its subscribers in
the process directly, as the same CDR bytes (``inproc``: in-process delivery, no DDS
between them); the orchestrator's topics and the control topics still go over DDS, and so
does a served topic while a reader outside the process is matched. The topics, the
lockstep and the bag stay the same, and so do the results: each node still processes by
stamp.

    python -m aist_selfdiag.runtime.composed NODE[,NODE...] --ros-args --params-file FILE
"""

from __future__ import annotations

import importlib
import sys

from rclpy.utilities import remove_ros_args

from aist_selfdiag.runtime.config import ConfigError
from aist_selfdiag.runtime.inproc import LocalDelivery
from aist_selfdiag.runtime.sim_node import SimNode, run_nodes

NODE_CLASSES = {
    'dynamics': 'DynamicsNode', 'fog': 'FogNode', 'star_tracker': 'StarTrackerNode',
    'attitude_controller': 'AttitudeControllerNode', 'calibrator': 'CalibratorNode',
    'noise_estimator': 'NoiseEstimatorNode', 'recorder': 'RecorderNode', 'player': 'PlayerNode',
}


def node_class(name: str) -> type[SimNode]:
    """The class of a graph node, from its module in aist_selfdiag.nodes."""
    if name not in NODE_CLASSES:
        raise ConfigError(f'unknown node {name!r} (known: {", ".join(NODE_CLASSES)})')
    module = importlib.import_module(f'aist_selfdiag.nodes.{name}')
    return getattr(module, NODE_CLASSES[name])


def main() -> None:
    args = remove_ros_args(sys.argv)[1:]
    if len(args) != 1:
        print('usage: python -m aist_selfdiag.runtime.composed NODE[,NODE...] --ros-args ...',
              file=sys.stderr)
        sys.exit(2)
    names = [n for n in args[0].split(',') if n]
    try:
        classes = [node_class(n) for n in names]
    except ConfigError as exc:
        print(f'{sys.argv[0]}: {exc}', file=sys.stderr)
        sys.exit(2)
    run_nodes(classes, LocalDelivery(names))


if __name__ == '__main__':
    main()
