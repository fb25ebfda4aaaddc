"""The Monte Carlo spread table, on reports made up with known errors and sigmas."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aist_selfdiag.report.campaign import format_table, spread


def fake_reports(n: int, sigma_scale: float, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    truth = {'scale_factor_error': [1e-3, 2e-3, 3e-3], 'bias_rad_s': [1e-5, 2e-5, 3e-5],
             'misalignment_rad': [[1e-3, 2e-3]] * 3, 'star_tracker_latency_s': 0.04,
             'asymmetric_scale_factor': [5e-5, -4e-5, 6e-5]}
    sig = {'scale_factor_error': [5e-6] * 3, 'bias_rad_s': [1e-7] * 3,
           'misalignment_rad': [[5e-6, 5e-6]] * 3, 'time_offset_s': 2e-4,
           'asymmetric_scale_factor': [5e-6] * 3}
    truth_key = {'time_offset_s': 'star_tracker_latency_s'}
    out = []
    for _ in range(n):
        cal = {'sigma': {k: (np.asarray(v) * sigma_scale).tolist() for k, v in sig.items()}}
        for k, v in sig.items():
            t = np.asarray(truth[truth_key.get(k, k)])
            cal[k] = (t + rng.standard_normal(np.shape(v)) * np.asarray(v)).tolist()
        out.append({'truth': truth, 'calibration': {'lsq': cal}})
    return out


def twelve_only(recs: list[dict]) -> list[dict]:
    """The records as a method without the time offset and asymmetric factors gives them
    (the paper method, or a campaign made before they existed)."""
    for r in recs:
        cal = r['calibration']['lsq']
        for k in ('time_offset_s', 'asymmetric_scale_factor'):
            cal.pop(k)
            cal['sigma'].pop(k)
    return recs


def test_honest_sigma_gives_ratio_near_one_and_most_within_three_sigma():
    rows = spread(fake_reports(400, 1.0), 'lsq')
    assert [r['parameter'] for r in rows][12:] == ['tau', 'a_1', 'a_2', 'a_3']
    for r in rows:
        assert 0.85 < r['std_over_sigma'] < 1.15, r
        assert r['within_3_sigma'] > 0.97
    assert 'dk_1' in format_table(rows, 'lsq', 400)


def test_optimistic_sigma_is_exposed():
    rows = spread(fake_reports(400, 0.5), 'lsq')
    assert all(r['std_over_sigma'] > 1.7 for r in rows)
    assert all(r['within_3_sigma'] < 0.95 for r in rows)


def test_nees_mean_is_the_number_of_parameters_when_sigma_is_honest():
    from aist_selfdiag.report.campaign import nees, nees_summary

    recs = fake_reports(400, 1.0, seed=3)
    values, dof = nees(recs, 'lsq')
    assert (dof == 16).all()
    s = nees_summary(recs, 'lsq')
    # mean of 400 chi2(16) values: sd sqrt(32 / 400) = 0.283; 4 sd
    assert abs(s['mean'] - 16.0) < 4 * 0.283
    assert s['lo'] < 16.0 < s['hi'] and s['hi'] - s['lo'] < 4 * 0.283 * 2
    # sigmas half the truth: each (e/s)^2 four times larger
    assert nees_summary(fake_reports(400, 0.5, seed=3), 'lsq')['mean'] > 50


def test_records_without_the_new_states_give_the_twelve():
    from aist_selfdiag.report.campaign import honesty, markdown_table, nees

    recs = twelve_only(fake_reports(50, 1.0, seed=5))
    rows = honesty(recs, 'lsq')
    assert [r['n'] for r in rows] == [50] * 12 + [0] * 4
    assert (nees(recs, 'lsq')[1] == 12).all()
    assert '| tau | ms | 0 | - |' in markdown_table(rows)


def test_a_parameter_not_estimated_is_left_out_of_its_row_and_of_nees():
    from aist_selfdiag.report.campaign import honesty, nees

    recs = fake_reports(50, 1.0, seed=4)
    for r in recs[:10]:
        r['calibration']['lsq']['scale_factor_error'][2] = None
        r['calibration']['lsq']['sigma']['scale_factor_error'][2] = None
    rows = honesty(recs, 'lsq')
    assert rows[2]['parameter'] == 'dk_3' and rows[2]['n'] == 40
    assert all(r['n'] == 50 for r in rows if r['parameter'] != 'dk_3')
    _values, dof = nees(recs, 'lsq')
    assert list(dof[:10]) == [15] * 10 and list(dof[10:]) == [16] * 40


def test_products_of_a_sweep(tmp_path):
    from aist_selfdiag.report.campaign import write_products

    runs = []
    for i, scale in enumerate((1.0, 2.0, 4.0)):
        for j, r in enumerate(fake_reports(20, 1.0, seed=10 + i)):
            # sigma and errors both grow with the swept value
            cal = r['calibration']['lsq']
            for k, t in (('scale_factor_error', 'scale_factor_error'),
                         ('bias_rad_s', 'bias_rad_s'), ('misalignment_rad', 'misalignment_rad'),
                         ('time_offset_s', 'star_tracker_latency_s'),
                         ('asymmetric_scale_factor', 'asymmetric_scale_factor')):
                err = np.asarray(cal[k]) - np.asarray(r['truth'][t])
                cal[k] = (np.asarray(r['truth'][t]) + scale * err).tolist()
                cal['sigma'][k] = (np.asarray(cal['sigma'][k]) * scale).tolist()
            runs.append({**r, 'index': i * 20 + j, 'seed': j + 1, 'value_index': i,
                         'status': 'ok', 'wall_s': 1.0, 'host': 'h'})
    doc = {'scenario': {'name': 'fake'}, 'knowledge': 'realistic', 'n_seeds': 20,
           'seeds': list(range(1, 21)), 'plan': runs, 'runs': runs, 'revision': 'r',
           'command': ['monte_carlo.py'],
           'sweep': {'name': 'star_tracker.sigma_cross_arcsec', 'values': [2.0, 5.0, 10.0]}}
    summary = write_products(doc, tmp_path)
    names = sorted(Path(f).name for f in summary['figures'])
    assert names == ['campaign_normalised_errors.png', 'campaign_spread_over_sigma.png',
                     'campaign_sweep_star_tracker_sigma_cross_arcsec.png']
    sig = [s['lsq']['rows'][0]['mean_sigma'] for s in summary['per_value']]
    assert sig == pytest.approx([5.0, 10.0, 20.0])  # 5 ppm times the scale
    md = (tmp_path / 'campaign.md').read_text()
    assert '### star_tracker.sigma_cross_arcsec = 10.0 (20 runs)' in md
    assert md.count('| dk_1 |') == 1 + 3  # the overall table and one per value
