"""The paper's scenario, seed 1, live: the self-diagnosis result the project exists for."""

from __future__ import annotations

import math

import pytest
from conftest import RunResult, run_all

DEG_H = math.pi / 180.0 / 3600.0
ARCSEC = math.pi / 180.0 / 3600.0
FIGURES = ('fig01', 'fig03', 'fig04', 'fig05', 'fig06', 'fig07', 'fig09', 'fig10', 'fig11',
           'fig12', 'fig13', 'fig14')


@pytest.fixture(scope='module')
def paper(tmp_path_factory) -> RunResult:
    out = tmp_path_factory.mktemp('paper') / 'run'
    return RunResult(run_all('--scenario', 'paper', '--seed', '1', '--out', str(out),
                             timeout=1500), out)


def test_paper_run_completes_with_table_report_and_figures(paper):
    assert paper.proc.returncode == 0, paper.proc.stderr
    out = paper.proc.stdout
    for stage in ('raw rms', 'calibrated rms', 'denoised rms'):
        assert stage in out
    names = {p.name[:5] for p in (paper.out / 'figures').glob('*.png')}
    assert set(FIGURES) <= names
    assert (paper.out / 'report.md').read_text().count('![') >= len(FIGURES)


def test_mismatch_stages_reach_the_papers_result(paper):
    m = paper.report['mismatch_deg_s']
    assert 0.003 <= max(m['raw']['max_abs']) <= 0.01            # the paper: 0.006
    sigma = [s * 180.0 / math.pi for s in paper.report['truth']['noise_sigma_rad_s']]
    assert max(m['calibrated']['turn_mean_abs_max']) < 5e-5
    for rms, s in zip(m['calibrated']['rms'], sigma):
        assert abs(rms - s) <= 0.1 * s
    assert max(m['denoised']['rms']) <= 1e-5                    # the paper: 0.00001
    assert m['calibrated']['window_s'][0] == 11100.0


def test_least_squares_errors_within_limits_and_three_sigma(paper):
    lsq = paper.report['calibration_errors']['lsq']
    for e in lsq['scale_factor_error']['error']:
        assert abs(e) <= 50e-6
    for e in lsq['bias_rad_s']['error']:
        assert abs(e) <= 0.1 * DEG_H
    for row in lsq['misalignment_rad']['error']:
        for e in row:
            assert abs(e) <= 20 * ARCSEC
    ratios = (lsq['scale_factor_error']['error_over_sigma'] + lsq['bias_rad_s']['error_over_sigma']
              + [r for row in lsq['misalignment_rad']['error_over_sigma'] for r in row])
    assert all(r <= 3.0 for r in ratios), ratios


def test_paper_method_reported_beside_least_squares(paper):
    cal = paper.report['calibration']
    assert cal['paper']['method'] == 'paper' and cal['lsq']['method'] == 'lsq'
    errs = paper.report['calibration_errors']['paper']
    assert all(e is not None for e in errs['scale_factor_error']['error'])
    # The paper's method finds the same errors, less precisely: within 200 ppm here.
    assert all(abs(e) < 200e-6 for e in errs['scale_factor_error']['error'])
    diag = paper.report['diagnostics']
    assert diag['worst_channel'] == 2 and diag['levels'] == [0, 0, 0]
