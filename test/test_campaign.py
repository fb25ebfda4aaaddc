"""Campaigns on Dask with real processes: a `dask scheduler` and two `dask worker`s on
localhost, one killed mid-run; an embedded local cluster interrupted by SIGINT and
resumed; --rerun; bad input.

The runs are a 120 s scenario written here (a few wall seconds each). To keep the module
short the interrupted campaign (one local worker) runs in the background while the
cluster campaign runs, and the same seeds run alone (run_all.py) on the core the killed
worker frees.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, run_all
from test_determinism import bag_messages
from test_reliability import alive, children, cmdline

from aist_selfdiag.runtime.config import read_params_file

MONTE_CARLO = ROOT / 'scripts' / 'monte_carlo.py'
SEEDS = (1, 2, 3, 4)
SHORT = """\
name: short
description: Two small turns, for campaign tests.
duration_s: 120.0
phases:
  - name: acquire
    start_s: 0.0
    end_s: 10.0
  - name: turns
    start_s: 10.0
    end_s: 120.0
    start_delay_s: 2.0
    slews:
      - {axis: X, angle_deg: 6.0, rate_deg_s: 1.0, dwell_s: 2.0}
      - {axis: Y, angle_deg: 6.0, rate_deg_s: 1.0, dwell_s: 2.0}
"""
# What a run's record carries of each method's estimate (the least squares also has the
# time offset and asymmetric scale factors, and the groups held at their prior).
ESTIMATES = ('scale_factor_error', 'bias_rad_s', 'misalignment_rad', 'time_offset_s',
             'asymmetric_scale_factor', 'sigma', 'not_estimated', 'fixed')


def campaign(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(MONTE_CARLO), '--no-progress', *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def start_campaign(*args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(MONTE_CARLO), '--no-progress', *args],
                            stdout=open(log, 'w'), stderr=subprocess.STDOUT, cwd=ROOT)


def doc(folder: Path) -> dict:
    return json.loads((folder / 'campaign.json').read_text())


def records(folder: Path) -> list[dict]:
    try:
        return doc(folder)['runs']
    except (OSError, ValueError):
        return []


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def wait_for(what: str, cond, timeout: float, every: float = 0.2):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f'not within {timeout:g} s: {what}')


def estimates(cal: dict) -> dict:
    return {m: {k: c[k] for k in ESTIMATES if k in c} for m, c in cal.items()}


def descendants(pid: int) -> list[int]:
    out = []
    for c in children(pid):
        out += [c, *descendants(c)]
    return out


def run_alone(base: Path, scenario: Path) -> dict[int, dict]:
    """The campaign's seeds, each run alone by run_all.py, one after the other."""
    out = {}
    for seed in SEEDS:
        d = base / f'alone{seed}'
        proc = run_all('--scenario', str(scenario), '--seed', str(seed), '--out', str(d),
                       '--single-process', '--knowledge', 'realistic')
        assert proc.returncode == 0, proc.stderr
        out[seed] = {'report': json.loads((d / 'report.json').read_text()),
                     'truth': read_params_file(d / 'truth.yaml'), 'bag': d / 'bag'}
    return out


def interrupt_and_resume(base: Path, scenario: Path) -> SimpleNamespace:
    """One local worker; runs 0-2 fail on purpose (a 1 ms lockstep deadline), runs 3-5
    are seeds 1-3 with the default deadline. SIGINT once run 3 is recorded: run 4 has
    started then, and run 5 cannot end before the campaign stops (a run lasts a few
    seconds). Then --resume."""
    folder = base / 'interrupted'
    proc = start_campaign('--scenario', str(scenario), '--seeds', '3', '--jobs', '1',
                          '--sweep', 'sim.lockstep_deadline_s=0.001,30', '--out', str(folder),
                          log=base / 'interrupted.log')
    wait_for('a finished run', lambda: any(r['status'] == 'ok' for r in records(folder)),
             300)
    os.kill(proc.pid, signal.SIGINT)
    code = proc.wait(timeout=120)
    after = doc(folder)
    left = lingering(folder)
    resumed = campaign('--resume', str(folder), timeout=300)
    return SimpleNamespace(folder=folder, code=code, log=(base / 'interrupted.log').read_text(),
                           after=after, left=left, resumed=resumed, final=doc(folder))


def lingering(folder: Path, timeout: float = 15.0) -> list[str]:
    """Command lines of processes still working in folder after up to timeout s."""
    def find() -> list[str]:
        return [c for c in (_cmd(int(p.name)) for p in Path('/proc').iterdir()
                            if p.name.isdigit()) if str(folder) in c]
    deadline = time.monotonic() + timeout
    while find() and time.monotonic() < deadline:
        time.sleep(0.5)
    return find()


def _cmd(pid: int) -> str:
    try:
        return cmdline(pid)
    except OSError:
        return ''


def cluster_campaign(base: Path, scenario: Path, pool: ThreadPoolExecutor) -> SimpleNamespace:
    """A scheduler and two workers (no nanny) on localhost; a 4-run campaign through
    --scheduler; worker w1 killed (SIGKILL) in the middle of its first run."""
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, '-m', 'dask', 'scheduler', '--host', '127.0.0.1', '--port',
             str(port), '--no-dashboard'], stdout=subprocess.DEVNULL,
            stderr=open(base / 'scheduler.log', 'w'), cwd=base))
        wait_for('the scheduler listening', lambda: _listening(port), 60)
        workers = {}
        for name in ('w1', 'w2'):
            log = base / f'{name}.log'
            workers[name] = subprocess.Popen(
                [sys.executable, '-m', 'dask', 'worker', address, '--nthreads', '1',
                 '--no-nanny', '--name', name, '--host', '127.0.0.1', '--no-dashboard',
                 '--local-directory', str(base / name)], stdout=subprocess.DEVNULL,
                stderr=open(log, 'w'), cwd=base)
            procs.append(workers[name])
        for name in workers:
            wait_for(f'{name} registered',
                     lambda n=name: 'Registered to' in (base / f'{n}.log').read_text(), 60)
        folder = base / 'cluster'
        camp = start_campaign('--scheduler', address, '--connect-timeout', '30', '--scenario',
                              str(scenario), '--seeds', str(len(SEEDS)), '--out', str(folder),
                              log=base / 'cluster.log')
        procs.append(camp)
        w1 = workers['w1'].pid
        # a run is forked from w1's forkserver and shows run_all.py's command line
        run = wait_for('a run on w1', lambda: [c for c in descendants(w1)
                                               if 'run_all.py' in _cmd(c)], 120)[0]
        run_cmd = _cmd(run)
        time.sleep(2.0)  # well inside the run
        tree = [run, *descendants(run)]
        workers['w1'].kill()
        workers['w1'].wait(10)
        alone = pool.submit(run_alone, base, scenario)  # on the core w1 leaves
        wait_for('the killed run and its nodes to end', lambda: not any(alive(p) for p in tree),
                 60)
        code = camp.wait(timeout=400)
        return SimpleNamespace(folder=folder, code=code, log=(base / 'cluster.log').read_text(),
                               killed_cmd=run_cmd, alone=alone, workers=workers)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(('127.0.0.1', port)) == 0


@pytest.fixture(scope='module')
def campaigns(tmp_path_factory) -> SimpleNamespace:
    base = tmp_path_factory.mktemp('campaigns')
    scenario = base / 'short.yaml'
    scenario.write_text(SHORT)
    with ThreadPoolExecutor(max_workers=2) as pool:
        interrupted = pool.submit(interrupt_and_resume, base, scenario)
        cluster = cluster_campaign(base, scenario, pool)
        rerun = campaign('--rerun', '1', '--out', str(cluster.folder), timeout=300)
        return SimpleNamespace(cluster=cluster, alone=cluster.alone.result(timeout=600),
                               interrupted=interrupted.result(timeout=600), rerun=rerun)


def test_a_lost_worker_has_its_run_done_elsewhere_none_lost_none_duplicated(campaigns):
    c = campaigns.cluster
    assert c.code == 0, c.log
    d = doc(c.folder)
    runs = d['runs']
    assert [r['index'] for r in runs] == [0, 1, 2, 3]
    assert sorted(r['seed'] for r in runs) == list(SEEDS)
    assert all(r['status'] == 'ok' and r['exit_code'] == 0 for r in runs)
    assert d['sessions'][0]['duplicates_discarded'] == 0
    # the run killed with w1 was done again, on w2, in a new folder
    killed_out = c.killed_cmd.split('--out ')[1].split()[0]
    redone = [r for r in runs if Path(r['out']).name.split('.')[0] == Path(killed_out).name]
    assert len(redone) == 1 and redone[0]['out'] != killed_out
    assert redone[0]['worker_name'] == 'w2'
    partial = Path(killed_out) / 'report.json'  # SIGTERM from its dying worker
    assert not partial.exists() or json.loads(partial.read_text())['status'] == 'interrupted'
    for r in runs:
        assert r['host'] == socket.gethostname() and r['wall_s'] > 0
        assert r['revision'] and r['dispersion']['truth.profile'] == 'realistic'


def test_campaign_estimates_equal_the_same_seeds_run_alone(campaigns):
    runs = doc(campaigns.cluster.folder)['runs']
    for r in runs:
        alone = campaigns.alone[r['seed']]
        assert r['calibration'] == estimates(alone['report']['calibration']), r['seed']
        assert r['truth'] == alone['report']['truth']
        truth = {k: v for k, v in alone['truth'].items() if k != 'truth.environment.table'}
        assert r['dispersion'] == truth
        # a campaign run and its graph are forks of a warm process; run alone, two new
        # interpreters: the same bag
        assert bag_messages(Path(r['out']) / 'bag') == bag_messages(alone['bag']), r['seed']
    # another seed, another draw: the comparison can fail
    assert runs[0]['dispersion'] != runs[1]['dispersion']
    assert runs[0]['calibration'] != runs[1]['calibration']


def test_campaign_runs_share_one_environment_table_and_build_their_report_in_the_worker(
        campaigns):
    """The environment table is built once per campaign (the first runs) and copied for
    the others: each run's table has its bytes, and its values are those a run alone
    tabulated for itself. The report is built in the worker process, not a child."""
    cache = sorted((campaigns.cluster.folder / 'runs' / 'environment_cache').iterdir())
    assert len(cache) == 1 and cache[0].suffix == '.npz', cache
    runs = [r for r in doc(campaigns.cluster.folder)['runs'] if r['status'] == 'ok']
    for r in runs:
        assert (Path(r['out']) / 'environment.npz').read_bytes() == cache[0].read_bytes()
        processes = json.loads((Path(r['out']) / 'report.json').read_text())['processes']
        assert 'campaign_worker' in processes and 'report' not in processes
        assert r['report_s'] > 0
    alone = np.load(next(iter(campaigns.alone.values()))['truth']['truth.environment.table'])
    with np.load(cache[0]) as cached:
        assert sorted(cached.files) == sorted(alone.files)
        for name in cached.files:
            np.testing.assert_array_equal(cached[name], alone[name], err_msg=name)


def test_rerun_repeats_a_run_exactly(campaigns):
    r = campaigns.rerun
    assert r.returncode == 0, r.stderr
    assert 'identical' in r.stdout
    folder = campaigns.cluster.folder
    old = doc(folder)['runs'][1]
    new_dir = folder / 'reruns' / 'run0001'
    report = json.loads((new_dir / 'report.json').read_text())
    assert estimates(report['calibration']) == old['calibration']
    assert bag_messages(new_dir / 'bag') == bag_messages(Path(old['out']) / 'bag')
    # campaign runs skip the per-run figures (--no-figures); the run looked at again has them
    assert not (Path(old['out']) / 'figures').exists()
    assert (Path(old['out']) / 'report.md').is_file()
    assert sorted((new_dir / 'figures').glob('*.png'))


def test_sigint_keeps_finished_runs_and_resume_does_only_the_missing(campaigns):
    it = campaigns.interrupted
    assert it.code == 130, it.log
    assert f'--resume {it.folder}' in it.log
    assert it.left == []  # no process of the campaign is left
    kept = it.after['runs']
    failed = [r for r in kept if r['status'] == 'failed']
    assert [r['index'] for r in failed] == [0, 1, 2]
    assert all(r['exit_code'] == 1 and r['reason'].startswith('no progress for 0.001 s')
               for r in failed)
    assert any(r['status'] == 'ok' for r in kept)
    missing = {p['index'] for p in it.after['plan']} - {r['index'] for r in kept}
    assert missing and it.after['sessions'][0]['interrupted']
    # --resume: the missing runs only; the kept records untouched
    assert it.resumed.returncode == 1, it.resumed.stderr  # the failed runs stay failed
    assert 'run 0 (seed 1) failed: no progress for 0.001 s' in it.resumed.stderr
    final = it.final
    assert [r['index'] for r in final['runs']] == [0, 1, 2, 3, 4, 5]
    assert [r for r in final['runs'] if r['index'] not in missing] == kept
    assert {r['index'] for r in final['runs'] if r['session'] == 2} == missing
    assert final['sessions'][1]['submitted'] == len(missing)
    for r in final['runs'][3:]:  # the default deadline: the same runs as run alone
        assert r['calibration'] == estimates(campaigns.alone[r['seed']]['report']
                                             ['calibration'])


BAD = [
    (['--sweep', 'star_tracker.sigma_crosss_arcsec=2,5'],
     'unknown parameter star_tracker.sigma_crosss_arcsec in --sweep'),
    (['--sweep', 'scenario.calibrate.turns=0,3'],
     '--sweep scenario.calibrate.turns: 0 is not a whole number of at least 1'),
    # quick's calibrate phase: 10 s delay, three 60 deg turns, 10 s dwell each; at 0.1 deg/s
    # and 0.02 deg/s^2 a turn is 5 s up, 595 s cruise, 5 s down: 10 + 3 * (605 + 10) s
    (['--sweep', 'scenario.calibrate.rate_deg_s=0.1'],
     "--sweep scenario.calibrate.rate_deg_s=0.1: the turns of phase 'calibrate' need "
     '1855 s, the phase lasts 380 s'),
]


@pytest.mark.parametrize('args,message', BAD)
def test_bad_sweep_is_refused_before_any_run(args, message, tmp_path):
    proc = campaign(*args, '--out', str(tmp_path / 'c'))
    assert proc.returncode == 2
    assert proc.stderr == f'monte_carlo.py: {message}\n'
    assert not (tmp_path / 'c').exists()


def test_unreachable_scheduler_and_no_campaign_exit_2(tmp_path):
    port = free_port()  # nothing listens there
    proc = campaign('--scheduler', f'tcp://127.0.0.1:{port}', '--connect-timeout', '1',
                    '--out', str(tmp_path / 'c'))
    assert proc.returncode == 2
    assert proc.stderr == (f'monte_carlo.py: cannot reach the scheduler at '
                           f'tcp://127.0.0.1:{port} within 1 s\n')
    assert not (tmp_path / 'c').exists()
    proc = campaign('--resume', str(tmp_path))
    assert (proc.returncode, proc.stderr) == (2, f'monte_carlo.py: {tmp_path} is no campaign '
                                                 '(no campaign.json)\n')
    (tmp_path / 'campaign.json').write_text('{"runs": []}')
    proc = campaign('--resume', str(tmp_path))
    assert (proc.returncode, proc.stderr) == (2, f'monte_carlo.py: {tmp_path}/campaign.json '
                                                 'is not a campaign file\n')


def test_sweep_names_and_values():
    import yaml

    from aist_selfdiag.runtime.campaign import parse_sweep, split_values, sweep_scenario
    from aist_selfdiag.runtime.config import ConfigError, load_params
    from aist_selfdiag.runtime.scenario import scenario_path

    defaults = load_params()
    assert split_values('2,5, 10') == ['2', '5', '10']
    assert split_values('[1, 2, 3],[4, 5, 6]') == ['[1, 2, 3]', '[4, 5, 6]']
    s = parse_sweep('star_tracker.sigma_cross_arcsec=2,5,10', defaults)
    assert s == {'name': 'star_tracker.sigma_cross_arcsec', 'kind': 'parameter',
                 'values': [2.0, 5.0, 10.0]}  # doubles stay doubles for ROS
    assert all(isinstance(v, float) for v in s['values'])
    with pytest.raises(ConfigError, match='a value is given twice'):
        parse_sweep('star_tracker.sigma_cross_arcsec=2,2.0', defaults)
    with pytest.raises(ConfigError, match='needs NAME=v1,v2'):
        parse_sweep('star_tracker.sigma_cross_arcsec', defaults)
    quick = scenario_path('quick').read_text()
    two = yaml.safe_load(sweep_scenario(quick, 'scenario.calibrate.turns', 2, 0.02))
    cal = next(p for p in two['phases'] if p['name'] == 'calibrate')
    assert [t['angle_deg'] for t in cal['slews']] == [60.0, -60.0]
    assert all(t['axis'] == 'worst' for t in cal['slews'])
    # a 60 deg turn at 1 deg/s and 0.02 deg/s^2 takes 110 s, 10 s dwell: 10 + 4 * 120 > 380
    with pytest.raises(ConfigError, match="need 490 s, the phase lasts 380 s"):
        sweep_scenario(quick, 'scenario.calibrate.turns', 4, 0.02)
    fast = yaml.safe_load(sweep_scenario(quick, 'scenario.calibrate.rate_deg_s', 1.5, 0.02))
    cal = next(p for p in fast['phases'] if p['name'] == 'calibrate')
    assert [t['rate_deg_s'] for t in cal['slews']] == [1.5] * 3
    assert fast['phases'][1] == yaml.safe_load(quick)['phases'][1]  # other phases as they were


def test_rerun_comparison_names_what_differs():
    from aist_selfdiag.runtime.campaign import compare

    rec = {'status': 'ok', 'exit_code': 0, 'dispersion': {'truth.x': 1.0},
           'calibration': {'lsq': {'bias_rad_s': [1e-5, 2e-5, 3e-5]}},
           'bag_digest': {'/fog/imu': 'aa', '/clock': 'bb'}}
    same = json.loads(json.dumps(rec))
    assert compare(rec, same) == []
    other = json.loads(json.dumps(rec))
    other['calibration']['lsq']['bias_rad_s'][1] = float(np.nextafter(2e-5, 1.0))  # 1 ulp
    other['bag_digest']['/fog/imu'] = 'ab'
    assert compare(rec, other) == ['calibration differs', 'bag differs on /fog/imu']
    assert compare(rec, {**rec, 'status': 'failed', 'exit_code': 1}) == \
        ['status ok (exit 0) against failed (exit 1)']


def test_progress_line_counts_and_eta():
    import io

    from aist_selfdiag.runtime.campaign import CampaignProgress, format_eta

    log = io.StringIO()
    p = CampaignProgress(total=10, already=2, failed=1, enabled=True, stream=log)
    assert p.line() == 'monte_carlo.py: 2/10 finished (1 failed), 0 running, ETA ?'
    p.t0 -= 30.0  # two runs in 30 s of this session: 15 s a run, six to go
    p.draw(running=2)
    p.run_ended(failed=False)
    p.run_ended(failed=True)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[-1].startswith('monte_carlo.py: 4/10 finished (2 failed), 0 running, ETA 1 min')
    assert format_eta(90.0) == '1 min 30 s' and format_eta(7300) == '2 h 01 min'
