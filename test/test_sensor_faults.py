"""Sensor faults as scenario events: validation, injection, and live runs that find them.

The live tests run the quick scenario's phases with one fault each (about 20 s a run), in
one process (`--single-process`: the same nodes, bags and estimates as seven processes,
test_single_process.py checks; about half the CPU, and these runs go two at a time) and
check report.json: the fault is found (ERROR) within its stated latency, no healthy
channel is flagged, and the least-squares calibration of every channel is within 3 sigma
of the truth before the fault (the healthy ones from all the data, the faulty one from
its data before the fault: the fault is not absorbed).
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from conftest import ROOT, run_all

from aist_selfdiag.common.units import DEG_H
from aist_selfdiag.plant.faults import (
    FaultEvent,
    FogFaults,
    StarTrackerFaults,
    from_param,
    parse_faults,
    to_param,
)
from aist_selfdiag.plant.fog import FogModel, datasheet_defaults
from aist_selfdiag.report.faults import fault_report
from aist_selfdiag.runtime.config import ConfigError, read_params_file
from aist_selfdiag.runtime.scenario import load_scenario

DEG = math.pi / 180.0
QUICK = yaml.safe_load((ROOT / 'aist_selfdiag' / 'scenarios' / 'quick.yaml').read_text())
EXAMPLES = [
    {'kind': 'fog_stuck', 'channel': 2, 'start_s': 600, 'value_deg_s': 0.5},
    {'kind': 'fog_bias_jump', 'channel': 1, 'start_s': 600, 'jump_deg_h': 50},
    {'kind': 'fog_noise_increase', 'channel': 3, 'start_s': 600, 'end_s': 900, 'factor': 10},
    {'kind': 'star_tracker_dropout', 'start_s': 600, 'end_s': 700},
]


def write_scenario(path: Path, faults: list[dict], **extra) -> Path:
    doc = dict(QUICK, name=path.stem, faults=faults, **extra)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


# --- unit: scenario entries ---------------------------------------------------------------

def test_examples_load_and_round_trip_through_the_parameter(tmp_path):
    sc = load_scenario(str(write_scenario(tmp_path / 'f.yaml', EXAMPLES)))
    assert [f.kind for f in sc.faults] == [e['kind'] for e in EXAMPLES]
    assert sc.faults[0] == FaultEvent('fog_stuck', 600.0, math.inf, 2, 0.5)
    assert sc.faults[2].end_s == 900.0 and sc.faults[3].channel is None
    assert from_param(to_param(sc.faults)) == sc.faults
    assert load_scenario('quick').faults == () and from_param(None) == ()


BAD = {
    'not_list': ({'kind': 'fog_stuck'}, ('faults', 'list')),
    'kind_unknown': ([{'kind': 'fog_melt', 'channel': 1, 'start_s': 1}], ('fault 1', 'kind')),
    'key_unknown': ([dict(EXAMPLES[0], factor=2)], ('fault 1', "'factor'")),
    'channel_on_dropout': ([dict(EXAMPLES[3], channel=1)], ('fault 1', "'channel'")),
    'channel_missing': ([{k: v for k, v in EXAMPLES[0].items() if k != 'channel'}],
                        ('fault 1', 'channel')),
    'channel_zero': ([dict(EXAMPLES[0], channel=0)], ('fault 1', 'channel', '1, 2 or 3')),
    'channel_text': ([dict(EXAMPLES[0], channel='Y')], ('fault 1', 'channel')),
    'amount_missing': ([{k: v for k, v in EXAMPLES[1].items() if k != 'jump_deg_h'}],
                       ('fault 1', 'jump_deg_h')),
    'amount_nan': ([dict(EXAMPLES[0], value_deg_s=math.nan)], ('fault 1', 'value_deg_s')),
    'amount_text': ([dict(EXAMPLES[1], jump_deg_h='big')], ('fault 1', 'jump_deg_h')),
    'jump_zero': ([dict(EXAMPLES[1], jump_deg_h=0)], ('fault 1', 'jump_deg_h')),
    'factor_one': ([dict(EXAMPLES[2], factor=1.0)], ('fault 1', 'factor', 'above 1')),
    'start_missing': ([{'kind': 'star_tracker_dropout'}], ('fault 1', 'start_s')),
    'start_negative': ([dict(EXAMPLES[3], start_s=-1)], ('fault 1', 'start_s')),
    'start_after_end': ([dict(EXAMPLES[3], start_s=2000, end_s=2100)], ('fault 1', 'start_s')),
    'end_before_start': ([EXAMPLES[0], dict(EXAMPLES[3], end_s=500)], ('fault 2', 'end_s')),
    'not_mapping': (['stuck'], ('fault 1', 'mapping')),
}


@pytest.mark.parametrize('name', sorted(BAD))
def test_invalid_fault_is_refused_in_one_line(name, tmp_path):
    faults, words = BAD[name]
    with pytest.raises(ConfigError) as err:
        load_scenario(str(write_scenario(tmp_path / 's.yaml', faults)))
    msg = str(err.value)
    assert '\n' not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_top_level_key_is_refused(tmp_path):
    path = tmp_path / 's.yaml'
    path.write_text(yaml.safe_dump(dict(QUICK, fault=EXAMPLES[:1])))
    with pytest.raises(ConfigError, match="unknown key 'fault'"):
        load_scenario(str(path))


def test_run_refuses_an_invalid_fault_before_any_node_starts(tmp_path):
    path = write_scenario(tmp_path / 's.yaml', [dict(EXAMPLES[0], channel=4)])
    out = tmp_path / 'out'
    proc = run_all('--scenario', str(path), '--out', str(out), timeout=120.0)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count('\n') == 1 and 'channel' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr and not (out / 'logs').exists()


# --- unit: injection ----------------------------------------------------------------------

def test_fog_faults_act_after_the_model_and_keep_its_random_stream():
    events = parse_faults([EXAMPLES[0], EXAMPLES[1], dict(EXAMPLES[2], end_s=602)], 1e4)
    faults = FogFaults(events)
    plain = FogModel(datasheet_defaults(), np.random.default_rng(5))
    faulty = FogModel(datasheet_defaults(), np.random.default_rng(5))
    w = np.radians([0.1, -0.2, 0.3])
    for k in range(5995, 6030):  # 599.5 ... 602.9 s at 10 Hz
        t = k * 100_000_000
        a = plain.sample(w, 0.1)
        b = faults.apply(t, faulty.sample(w, 0.1), faulty.white_noise)
        if t < 600_000_000_000:
            assert np.array_equal(a, b)
            continue
        assert b[1] == 0.5 * DEG                                   # stuck
        assert b[0] == pytest.approx(a[0] + 50.0 * DEG_H, abs=1e-15)  # bias jump
        expected = a[2] + (9.0 * plain.white_noise[2] if t < 602_000_000_000 else 0.0)
        assert b[2] == pytest.approx(expected, abs=1e-15)            # noise x 10, ends


def test_star_tracker_dropout_interval():
    st = StarTrackerFaults(parse_faults([EXAMPLES[3], EXAMPLES[0]], 1e4))
    assert [st.dropout(round(t * 1e9)) for t in (599.8, 600.0, 699.8, 700.0)] == \
        [False, True, True, False]


def test_fault_report_matches_detections():
    def status(name, **values):
        return SimpleNamespace(name=name, values=[SimpleNamespace(key=k, value=str(v))
                                                  for k, v in values.items()])

    msgs = [SimpleNamespace(status=[
        status('fog/channel_1', fault='none'),
        status('fog/channel_2', fault='stuck', fault_detected_s=600.9, fault_onset_s=600.0),
        status('fog/channel_3', fault='none'),
        status('star_tracker', dropout_detected_s=604.9, dropout_last_valid_s=599.8)])] * 2
    msgs.append(SimpleNamespace(status=[status('star_tracker', dropout_detected_s=913.3)]))
    events = parse_faults([EXAMPLES[0], EXAMPLES[3], EXAMPLES[1]], 1e4)
    rows, unexplained = fault_report(events, msgs)
    assert [(r['kind'], r['detected_s']) for r in rows] == [
        ('fog_stuck', 600.9), ('star_tracker_dropout', 604.9), ('fog_bias_jump', None)]
    assert rows[0]['latency_s'] == pytest.approx(0.9) and rows[0]['detected_as'] == 'stuck'
    assert [d['detected_s'] for d in unexplained] == [913.3]


# --- live: one run per fault --------------------------------------------------------------

def stated_latency_s(kind: str, p: dict) -> float:
    """The detection latency the parameters file states for a kind of fault."""
    return {
        'fog_stuck': p['diagnosis.fault_stuck_s'],
        'fog_bias_jump': 2.0 * p['diagnosis.fault_jump_window_s'],
        'fog_noise_increase': p['diagnosis.fault_noise_window_s'] + 0.5,
        'star_tracker_dropout': p['diagnosis.st_dropout_s'],
    }[kind]


DETECTED_AS = {'fog_stuck': 'stuck', 'fog_bias_jump': 'bias_jump',
               'fog_noise_increase': 'noise', 'star_tracker_dropout': 'dropout'}
# name -> (the fault, the seed). The stuck Y gyro (from 600 s, in the second Y turn of the
# quick scenario) takes the rate damping of the Y axis away from the attitude controller,
# which reads /fog/imu: the spacecraft swings at up to ~2 deg/s for the rest of the run and
# the star tracker loses its solution at times (real dropouts, above its rate limit).
LIVE = {
    'fog_stuck': (EXAMPLES[0], 7),
    'fog_bias_jump': (EXAMPLES[1], 5),
    'fog_noise_increase': ({'kind': 'fog_noise_increase', 'channel': 3, 'start_s': 450.0,
                            'factor': 10.0}, 3),
    'star_tracker_dropout': (EXAMPLES[3], 7),
}


@pytest.fixture(scope='module')
def fault_runs(tmp_path_factory) -> dict[str, tuple[tuple[int, str], Path]]:
    """The four runs, two at a time (name -> (exit code and stderr, output directory))."""
    tmp = tmp_path_factory.mktemp('faults')

    def one(name: str):
        fault, seed = LIVE[name]
        scenario = write_scenario(tmp / f'{name}.yaml', [fault])
        out = tmp / name
        proc = run_all('--scenario', str(scenario), '--seed', str(seed), '--out', str(out),
                       '--single-process')
        return (proc.returncode, proc.stderr), out

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(LIVE, pool.map(one, LIVE)))


@pytest.mark.parametrize('name', list(LIVE))
def test_fault_found_within_latency_and_healthy_channels_calibrated(name, fault_runs):
    fault = LIVE[name][0]
    (code, stderr), out = fault_runs[name]
    assert code == 0, stderr
    report = json.loads((out / 'report.json').read_text())
    params = read_params_file(out / 'params.yaml')

    (row,) = report['faults']
    assert row['kind'] == fault['kind'] and row['detected_as'] == DETECTED_AS[fault['kind']]
    assert row['detected_s'] is not None, report['faults']
    assert 0.0 <= row['latency_s'] <= stated_latency_s(fault['kind'], params), row
    unexplained = report['unexplained_fault_detections']
    assert not [d for d in unexplained if d['channel'] is not None], unexplained  # no healthy FOG
    if fault['kind'] != 'fog_stuck':
        assert unexplained == []

    diag = report['diagnostics']
    channel = fault.get('channel')
    if channel is None:
        assert diag['star_tracker_level'] == 0  # the dropout has ended
        st = diag['star_tracker_values']
        assert float(st['dropout_end_s']) == pytest.approx(fault['end_s'])
        assert float(st['dropout_detected_s']) == pytest.approx(row['detected_s'])
    else:
        assert diag['levels'][channel - 1] == 2
        assert diag['final_values'][channel - 1]['fault'] == DETECTED_AS[fault['kind']]
        verdict = diag['verdicts'][0]
        assert verdict['worst_channel'] != channel - 1  # no calibration turns about it

    err = report['calibration_errors']['lsq']
    for i in range(3):
        z = [err['scale_factor_error']['error_over_sigma'][i],
             err['bias_rad_s']['error_over_sigma'][i],
             *err['misalignment_rad']['error_over_sigma'][i]]
        assert all(v is not None and v < 3.0 for v in z), (i + 1, z)
