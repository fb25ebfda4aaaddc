"""The Monte Carlo spread table, on reports made up with known errors and sigmas."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aist_selfdiag.report.campaign import format_table, spread


def fake_reports(n: int, sigma_scale: float, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    truth = {'scale_factor_error': [1e-3, 2e-3, 3e-3], 'bias_rad_s': [1e-5, 2e-5, 3e-5],
             'misalignment_rad': [[1e-3, 2e-3]] * 3}
    sig = {'scale_factor_error': [5e-6] * 3, 'bias_rad_s': [1e-7] * 3,
           'misalignment_rad': [[5e-6, 5e-6]] * 3}
    out = []
    for _ in range(n):
        cal = {'sigma': {k: (np.asarray(v) * sigma_scale).tolist() for k, v in sig.items()}}
        for k, v in truth.items():
            cal[k] = (np.asarray(v) + rng.standard_normal(np.shape(v)) * np.asarray(sig[k])
                      ).tolist()
        out.append({'truth': truth, 'calibration': {'lsq': cal}})
    return out


def test_honest_sigma_gives_ratio_near_one_and_most_within_three_sigma():
    rows = spread(fake_reports(400, 1.0), 'lsq')
    assert len(rows) == 12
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
    assert (dof == 12).all()
    s = nees_summary(recs, 'lsq')
    # mean of 400 chi2(12) values: sd sqrt(24 / 400) = 0.245; 4 sd
    assert abs(s['mean'] - 12.0) < 4 * 0.245
    assert s['lo'] < 12.0 < s['hi'] and s['hi'] - s['lo'] < 4 * 0.245 * 2
    # sigmas half the truth: each (e/s)^2 four times larger
    assert nees_summary(fake_reports(400, 0.5, seed=3), 'lsq')['mean'] > 40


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
    assert list(dof[:10]) == [11] * 10 and list(dof[10:]) == [12] * 40


def test_products_of_a_sweep(tmp_path):
    from aist_selfdiag.report.campaign import write_products

    runs = []
    for i, scale in enumerate((1.0, 2.0, 4.0)):
        for j, r in enumerate(fake_reports(20, 1.0, seed=10 + i)):
            # sigma and errors both grow with the swept value
            cal = r['calibration']['lsq']
            for k in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad'):
                err = np.asarray(cal[k]) - np.asarray(r['truth'][k])
                cal[k] = (np.asarray(r['truth'][k]) + scale * err).tolist()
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
