"""The live graph end to end: real node processes over DDS, a real MCAP bag read back."""

from __future__ import annotations

from collections import Counter

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from truth_checks import predicted_raw_turn_means, raw_turn_tolerance_deg_s

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.runtime import graph
from aist_selfdiag.runtime.config import load_params
from aist_selfdiag.runtime.scenario import load_scenario


def test_quick_run_exits_zero_and_writes_outputs(quick_seed7):
    r = quick_seed7
    assert r.proc.returncode == 0, r.proc.stderr
    assert 'Traceback' not in r.proc.stderr
    assert (r.bag / 'metadata.yaml').exists()
    assert r.report is not None
    for key in ('scenario', 'seed', 'sim_time_s', 'wall_time_s', 'real_time_factor', 'truth',
                'mismatch_deg_s', 'messages'):
        assert key in r.report
    assert r.report['seed'] == 7 and r.report['scenario'] == 'quick'
    assert 'real-time factor' in r.proc.stdout


def test_bag_is_rosbag2_v9_mcap_with_definitions_and_qos(quick_seed7):
    meta = yaml.safe_load((quick_seed7.bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in info['topics_with_message_count']}
    assert set(topics) == {t.name for t in graph.TOPICS}
    for meta_t in topics.values():
        assert meta_t['offered_qos_profiles']
        assert meta_t['type_description_hash'].startswith('RIHS01_')
    with AnyReader([quick_seed7.bag], default_typestore=typestore()) as reader:
        for c in reader.connections:
            assert c.msgdef.data, c.topic


def test_message_counts_match_rates_and_publishers(quick_seed7):
    params = load_params()
    duration = load_scenario('quick').duration_s
    with AnyReader([quick_seed7.bag], default_typestore=typestore()) as reader:
        counts = Counter()
        last = {}
        for conn, t, _raw in reader.messages():
            counts[conn.topic] += 1
            last[conn.topic] = t
    fog_hz = params['fog.rate_hz']
    st_hz = params['star_tracker.rate_hz']
    assert counts['/fog/imu'] == round(fog_hz * duration)
    assert counts['/star_tracker/attitude'] == round(st_hz * duration)
    assert counts['/truth/angular_velocity'] == round(fog_hz * duration)
    assert counts['/truth/attitude'] == round(st_hz * duration)
    assert counts['/clock'] == round(duration / params['sim.clock_period_s'])
    assert counts['/maneuver/phase'] == round(params['sim.control_rate_hz'] * duration)
    assert last['/clock'] == int(duration * 1e9)  # log time = simulation time
    published = quick_seed7.report['published']
    assert published, 'nodes reported no counts'
    for topic, n in published.items():
        assert counts[topic] == n, topic


def test_raw_mismatch_matches_the_truths_prediction(quick_seed7):
    # The largest per-turn mean raw mismatch per axis against the noise-free prediction
    # from the true rates and the drawn FOG errors (truth_checks), within 4 sigma of the
    # turn mean's noise (and 3 sigma of bias wander).
    raw = quick_seed7.report['mismatch_deg_s']['raw']
    truth = quick_seed7.report['truth']
    turns = predicted_raw_turn_means(quick_seed7.bag, truth)
    assert len(turns) >= 9  # six turns and three calibration turns
    predicted = np.max([np.abs(m) for m, _ in turns.values()], axis=0)
    tol = raw_turn_tolerance_deg_s(truth, min(n for _, n in turns.values()))
    assert np.all(np.abs(np.asarray(raw['turn_mean_abs_max']) - predicted) <= tol), (
        raw['turn_mean_abs_max'], predicted, tol)
    assert np.all(predicted > 10 * tol)  # the errors are far above the noise: it can fail
