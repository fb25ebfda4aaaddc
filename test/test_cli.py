"""Command lines: usage errors in one line (exit 2), and the progress display in a log."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest
from conftest import ROOT

from aist_selfdiag.runtime.progress import Progress

SCRIPTS = ROOT / 'scripts'

USAGE_ERRORS = [
    ('run_all.py', ['--seed', 'notanumber'], "argument --seed: invalid int value: 'notanumber'"),
    ('run_all.py', ['--bogus'], 'unrecognized arguments: --bogus'),
    ('run_all.py', ['--seed'], 'argument --seed: expected one argument'),
    ('run_all.py', ['--replay'], 'argument --replay: expected one argument'),
    ('run_all.py', ['--replay', 'x', '--no-report'], '--no-report is for live runs, not --replay'),
    ('run_all.py', ['--replay', 'x', '--environment-cache', 'c'],
     '--environment-cache is for live runs, not --replay'),
    ('bench.py', ['--runs', 'three'], "argument --runs: invalid int value: 'three'"),
    ('bench.py', ['--bogus'], 'unrecognized arguments: --bogus'),
    ('bench.py', ['--scenarios'], 'argument --scenarios: expected one argument'),
    ('monte_carlo.py', ['--seeds', '2.5'], "argument --seeds: invalid int value: '2.5'"),
    ('monte_carlo.py', ['--bogus', 'x'], 'unrecognized arguments: --bogus x'),
    ('monte_carlo.py', ['--jobs'], 'argument --jobs: expected one argument'),
]


@pytest.mark.parametrize('script,args,message', USAGE_ERRORS)
def test_usage_error_is_one_line_and_exit_2(script, args, message):
    proc = subprocess.run([sys.executable, str(SCRIPTS / script), *args], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == f'{script}: {message}\n'
    assert proc.stdout == ''


def test_help_still_shows_the_usage():
    proc = subprocess.run([sys.executable, str(SCRIPTS / 'run_all.py'), '--help'],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 0 and proc.stdout.startswith('usage: run_all.py')


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _feed(progress: Progress, total: float, step: float, phases: tuple[str, ...]) -> None:
    t = 0.0
    while t < total:
        t = min(total, t + step)
        progress.update(t, phases[int(t / total * len(phases) * 0.999999)])
    progress.close()


def test_progress_in_a_log_is_one_plain_line_per_tenth():
    log = io.StringIO()
    _feed(Progress(12000.0, True, stream=log), 12000.0, 10.0, ('hold', 'turns'))
    text = log.getvalue()
    assert '\r' not in text
    lines = text.splitlines()
    assert [ln.split()[1] for ln in lines] == [f'{k}%' for k in range(10, 101, 10)]
    for k, ln in enumerate(lines, start=1):
        assert ln.startswith(f'run_all.py: {10 * k}% {1200 * k}/12000 sim s, phase ')
        assert ('phase hold,' if k <= 5 else 'phase turns,') in ln
        assert ' RTF ' in ln and ln.endswith(' wall s')


def test_progress_in_a_log_counts_from_the_first_stamp():
    log = io.StringIO()
    p = Progress(100.0, True, t0_s=500.0, stream=log)
    for t in (505.0, 549.0, 550.0, 551.0, 600.0):  # jumps skip tenths: one line each
        p.update(t, 'replay')
    assert [ln.split()[1] for ln in log.getvalue().splitlines()] == ['40%', '50%', '100%']


def test_progress_on_a_terminal_is_a_bar_and_off_is_silent():
    tty = _Terminal()
    _feed(Progress(1000.0, True, stream=tty), 1000.0, 1.0, ('hold',))
    assert '\r' in tty.getvalue() and 'sim s' in tty.getvalue()
    off = io.StringIO()
    _feed(Progress(1000.0, False, stream=off), 1000.0, 1.0, ('hold',))
    assert off.getvalue() == ''


def test_a_closed_output_pipe_loses_no_output(tmp_path):
    # `run_all.py ... | head`: the reader goes away before the table is printed; the run
    # still ends well and its calibration.json stands.
    import json

    import bag_factory

    case = bag_factory.write_case('good', tmp_path)
    proc = subprocess.Popen([sys.executable, str(SCRIPTS / 'run_all.py'), '--replay',
                             str(case.path), '--out', str(tmp_path / 'out'), '--no-progress',
                             '--imu-topic', bag_factory.IMU_TOPIC, '--attitude-topic',
                             bag_factory.ATTITUDE_TOPIC], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    doc = json.loads((tmp_path / 'out' / 'calibration.json').read_text())
    assert 'lsq' in doc['calibration'] and 'status' not in doc
