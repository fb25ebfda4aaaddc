"""Console-script entry points of the nodes: ``ros2 run aist_selfdiag NODE --ros-args ...``.

Each starts one node as ``python -m aist_selfdiag.nodes.NODE`` does, after a look at the
DDS profile the environment names (FASTRTPS_DEFAULT_PROFILES_FILE): a TLS profile whose
certificate files cannot be read would make Fast DDS fall back to plain TCP, so the node
refuses to start (one line, exit 2); when the profile uses TLS and OPENSSL_CONF is unset,
the shipped tls_openssl.cnf is used (peers must present a certificate of the CA). When the
environment names no profile, the node loads local.xml as run_all.py's children do
(writers' heartbeat 0.1 s).
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from aist_selfdiag.runtime.config import ConfigError

NODES = ('dynamics', 'fog', 'star_tracker', 'attitude_controller', 'calibrator',
         'noise_estimator', 'recorder', 'player')


def prepare_environment(env: dict | None = None) -> None:
    """Checks the DDS profile in the environment (ConfigError); sets OPENSSL_CONF for TLS,
    the local profile when none is named."""
    from aist_selfdiag.runtime import external
    from aist_selfdiag.runtime.processes import LOCAL_DDS_PROFILE

    env = os.environ if env is None else env
    name = env.get('FASTRTPS_DEFAULT_PROFILES_FILE')
    if not name:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(LOCAL_DDS_PROFILE)
        return
    path = Path(name)
    prof = external.read_profile(path)
    if prof.uses_tls and not env.get('OPENSSL_CONF'):
        env['OPENSSL_CONF'] = str(external.dds_dir() / external.OPENSSL_CONF_FILE)
    external.check_profile(path, env)


def run(name: str) -> None:
    """Starts node ``name`` in this process (rclpy reads the --ros-args of sys.argv)."""
    try:
        prepare_environment()
    except ConfigError as exc:
        print(f'{name}: {exc}', file=sys.stderr)
        sys.exit(2)
    importlib.import_module(f'aist_selfdiag.nodes.{name}').main()


def dynamics() -> None:
    run('dynamics')


def fog() -> None:
    run('fog')


def star_tracker() -> None:
    run('star_tracker')


def attitude_controller() -> None:
    run('attitude_controller')


def calibrator() -> None:
    run('calibrator')


def noise_estimator() -> None:
    run('noise_estimator')


def recorder() -> None:
    run('recorder')


def player() -> None:
    run('player')
