"""A ROS workspace holding a copy of this repository, built with colcon from PyPI
(.venv/bin/colcon, requirements-colcon.txt) on the venv's ROS wheels; the installed entry
point of the calibrator then joins a running graph (a replay run waiting for it).

Layout: ws/src/aist_selfdiag (the repository) and ws/src/aist_selfdiag_msgs, a link to
its msg_defs/: colcon's crawl stops at a folder holding a package.xml, so the interface
package inside the repository is found only through the link (or ``--paths``).

The default test builds a workspace without the link: the ament_python package alone, the
interface package coming from the venv (which `make venv` built from the same
CMakeLists.txt). Building both packages costs about a minute of compiling more: that test
runs with AIST_FULL_COLCON=1.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import bag_factory as bf
import pytest
from conftest import ROOT, RUN_ALL

from aist_selfdiag.runtime.graph import LIVE_NODES, REPLAY_NODES
from aist_selfdiag.runtime.processes import DomainLease

COLCON = ROOT / '.venv' / 'bin' / 'colcon'
PY = ROOT / '.venv' / 'bin' / 'python'
NODES = sorted(set(LIVE_NODES) | set(REPLAY_NODES))

pytestmark = [pytest.mark.colcon,
              pytest.mark.skipif(not COLCON.exists(), reason='make venv installs colcon')]


def clean_env(**extra: str) -> dict[str, str]:
    """No ROS, colcon or ament variables of this process (as a fresh shell has them)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(('ROS_', 'AMENT_', 'COLCON_', 'CMAKE_PREFIX', 'FASTRTPS_',
                                '_ROS_WHEELS', 'VIRTUAL_ENV'))
           and k not in ('PYTHONPATH', 'LD_LIBRARY_PATH')}
    env.update(extra)
    return env


def repo_files() -> list[str]:
    """The repository's tracked files (git), else every file but the ignored folders."""
    try:
        out = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout
        return [f for f in out.decode().split('\0') if f and (ROOT / f).is_file()]
    except (OSError, subprocess.CalledProcessError):
        skip = {'.git', '.venv', 'build', 'install', 'log', 'runs', '__pycache__'}
        return [str(p.relative_to(ROOT)) for p in ROOT.rglob('*')
                if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]


def make_workspace(ws: Path, link_msgs: bool) -> Path:
    """ws/src/aist_selfdiag, a copy; with link_msgs, ws/src/aist_selfdiag_msgs too."""
    src = ws / 'src' / 'aist_selfdiag'
    for rel in repo_files():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    if link_msgs:
        (ws / 'src' / 'aist_selfdiag_msgs').symlink_to('aist_selfdiag/msg_defs')
    return ws


def colcon_build(ws: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(COLCON), 'build', *args], cwd=ws, env=clean_env(),
                          capture_output=True, text=True, timeout=900)


def in_workspace(ws: Path, command: str) -> list[str]:
    """A bash command line run after sourcing the workspace's install/setup.bash."""
    return ['bash', '-c', f'source {ws}/install/setup.bash && {command}']


def built(ws: Path) -> list[str]:
    """The packages colcon installed (its marker files)."""
    return sorted(p.name for p in (ws / 'install').glob('*/share/colcon-core/packages/*'))


def check_install(ws: Path) -> None:
    """What `ros2 run` and the ament index need of the installed package."""
    inst = ws / 'install' / 'aist_selfdiag'
    for node in NODES:
        exe = inst / 'lib' / 'aist_selfdiag' / node
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    share = inst / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'aist_selfdiag').exists()
    assert (share / 'aist_selfdiag' / 'package.xml').is_file()
    for f in ('local.xml', 'peers.xml', 'tls.xml', 'tls_openssl.cnf'):
        assert (share / 'aist_selfdiag' / 'config' / 'dds' / f).is_file(), f


def imported_from(ws: Path, module: str) -> str:
    cmd = f'{PY} -c "import {module} as m; print(m.__file__)"'
    proc = subprocess.run(in_workspace(ws, cmd), env=clean_env(), capture_output=True,
                          text=True, timeout=120, cwd=ws)  # not the repository's folder
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


def installed_calibrator_joins_a_replay(ws: Path, tmp: Path) -> dict:
    """run_all.py --replay --external calibrator, and the workspace's calibrator started
    by hand on the run's domain; the calibration document of the run."""
    bag = bf.write_case('good', tmp).path
    out = tmp / 'replay'
    lease = DomainLease()
    dom = lease.domain_id
    lease.release()
    env = clean_env()
    run = subprocess.Popen([str(PY), str(RUN_ALL), '--no-progress', '--no-figures', '--replay',
                            str(bag),
                            '--imu-topic', bf.IMU_TOPIC, '--attitude-topic', bf.ATTITUDE_TOPIC,
                            '--out', str(out), '--external', 'calibrator',
                            '--external-wait', '120', '--domain-id', str(dom)],
                           env=env, cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    node = None
    try:
        deadline = time.monotonic() + 120
        while not (out / 'params.yaml').exists():
            assert run.poll() is None, run.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.1)
        exe = ws / 'install' / 'aist_selfdiag' / 'lib' / 'aist_selfdiag' / 'calibrator'
        node = subprocess.Popen(
            in_workspace(ws, f'exec {exe} --ros-args --params-file {out / "params.yaml"}'),
            env={**env, 'ROS_DOMAIN_ID': str(dom)}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, cwd=ws)
        _, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
        node_out, _ = node.communicate(timeout=60)
        assert node.returncode == 0, node_out
    finally:
        for p in (run, node):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    return json.loads((out / 'calibration.json').read_text())


def test_colcon_build_and_the_installed_calibrator_joins_a_graph(tmp_path):
    ws = make_workspace(tmp_path / 'ws', link_msgs=False)
    proc = colcon_build(ws)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert built(ws) == ['aist_selfdiag']
    check_install(ws)
    assert imported_from(ws, 'aist_selfdiag').startswith(str(ws / 'install')), \
        'the workspace does not take its own copy'
    doc = installed_calibrator_joins_a_replay(ws, tmp_path)
    assert doc['calibration']['lsq']['samples'] > 0


@pytest.mark.skipif(not os.environ.get('AIST_FULL_COLCON'),
                    reason='builds the interface package too (a minute more): '
                           'AIST_FULL_COLCON=1')
def test_colcon_builds_both_packages_of_the_repository(tmp_path):
    ws = make_workspace(tmp_path / 'ws', link_msgs=True)
    proc = colcon_build(ws)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert built(ws) == ['aist_selfdiag', 'aist_selfdiag_msgs']
    check_install(ws)
    msgs = ws / 'install' / 'aist_selfdiag_msgs'
    assert imported_from(ws, 'aist_selfdiag_msgs.msg').startswith(str(msgs))
    doc = installed_calibrator_joins_a_replay(ws, tmp_path)
    assert doc['calibration']['lsq']['samples'] > 0
