"""The Monte Carlo spread table, on reports made up with known errors and sigmas."""

from __future__ import annotations

import numpy as np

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
