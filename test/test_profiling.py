"""The loop profiles that scripts/bench.py --profile asks the node processes for
(runtime/profiling.py): written only when asked, and read so that a built-in's time counts
for the file that called it. No ROS."""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.runtime import profiling


def _numpy_heavy(n: int) -> float:
    """Almost all of its time is in numpy's built-ins (C functions, no Python wrapper of
    numpy's own in between), called from this file."""
    a = np.arange(9.0).reshape(3, 3)
    s = 0.0
    for _ in range(n):
        s += np.dot(a, a).item(0)
    return s


def _python_light(n: int) -> float:
    return sum(math.sqrt(i) for i in range(n))


def test_nothing_is_profiled_unless_asked(monkeypatch, tmp_path):
    monkeypatch.delenv(profiling.PROFILE_ENV, raising=False)
    assert profiling.start('calibrator') is None
    profiling.stop(None)  # nothing to write
    assert not list(tmp_path.iterdir())


def test_builtins_count_for_their_callers_file(monkeypatch, tmp_path):
    monkeypatch.setenv(profiling.PROFILE_ENV, str(tmp_path / 'profiles'))
    running = profiling.start('graph')
    _numpy_heavy(20000)
    _python_light(20000)
    profiling.stop(running)
    files = list((tmp_path / 'profiles').glob('graph-*.prof'))
    assert len(files) == 1
    rows = profiling.shares(files)
    share = {group: s for group, _t, s in rows}
    assert math.isclose(sum(share.values()), 1.0, rel_tol=1e-9)
    # numpy's dot and sum are built-ins: without handing their time to the caller the
    # built-ins' '~' would hold most of it
    assert share.get('test_profiling.py', 0.0) > 0.8, rows[:5]
    assert share.get('~', 0.0) < 0.05, rows[:5]
    assert rows == sorted(rows, key=lambda r: -r[1])


def test_source_groups_name_the_project_file_or_the_package():
    assert profiling.source_group('/x/y/aist_selfdiag/onboard/noise.py') == \
        'aist_selfdiag/onboard/noise.py'
    assert profiling.source_group(
        '/v/lib/python3.11/site-packages/rclpy/executors.py') == 'rclpy'
    assert profiling.source_group('/v/lib/python3.11/site-packages/six.py') == 'six'
    assert profiling.source_group('/usr/lib/python3.11/threading.py') == 'python: threading.py'
    assert profiling.source_group('~') == '~'
