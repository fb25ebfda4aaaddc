"""The paper's scenario, seed 1, live, realistic knowledge (the default): the self-diagnosis
result the project exists for, with the plant drawn off the nominal model the on-board
software knows (DESIGN 4a).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import RunResult, run_all
from truth_checks import predicted_raw_turn_means, raw_turn_tolerance_deg_s

FIGURES = ('fig01', 'fig03', 'fig04', 'fig05', 'fig06', 'fig07', 'fig09', 'fig10', 'fig11',
           'fig12', 'fig13', 'fig14')
KEYS = ('scale_factor_error', 'bias_rad_s', 'misalignment_rad')


@pytest.fixture(scope='module')
def paper(tmp_path_factory) -> RunResult:
    out = tmp_path_factory.mktemp('paper') / 'run'
    return RunResult(run_all('--scenario', 'paper', '--seed', '1', '--out', str(out),
                             timeout=1500, figures=True), out)


def test_paper_run_completes_with_table_report_and_figures(paper):
    assert paper.proc.returncode == 0, paper.proc.stderr
    assert paper.report['knowledge'] == 'realistic'
    out = paper.proc.stdout
    for stage in ('raw rms', 'calibrated rms', 'denoised rms'):
        assert stage in out
    names = {p.name[:5] for p in (paper.out / 'figures').glob('*.png')}
    assert set(FIGURES) <= names
    assert (paper.out / 'report.md').read_text().count('![') >= len(FIGURES)


def test_raw_mismatch_matches_the_truths_prediction(paper):
    raw = paper.report['mismatch_deg_s']['raw']
    truth = paper.report['truth']
    turns = predicted_raw_turn_means(paper.bag, truth)
    predicted = np.max([np.abs(m) for m, _ in turns.values()], axis=0)
    tol = raw_turn_tolerance_deg_s(truth, min(n for _, n in turns.values()))
    assert np.all(np.abs(np.asarray(raw['turn_mean_abs_max']) - predicted) <= tol)


def test_mismatch_stages_reach_the_papers_result(paper):
    m = paper.report['mismatch_deg_s']
    assert m['calibrated']['window_s'][0] == 11100.0
    # Calibrated: no systematic part left, every per-turn |mean| below the paper's 0.00001.
    assert max(m['calibrated']['turn_mean_abs_max']) < 1e-5, m['calibrated']
    # Its rms is the gyro's own white noise (the drawn truth's sigma per sample): the rms of
    # 9,000 samples is within 2 % of sigma at 3 sigma, the residual calibration adds little.
    sigma = np.asarray(paper.report['truth']['noise_sigma_rad_s']) * 180.0 / math.pi
    assert np.all(np.abs(np.asarray(m['calibrated']['rms']) / sigma - 1.0) <= 0.1)
    # Noise removal at least halves it on every axis, under the realistic model errors.
    assert np.all(np.asarray(m['denoised']['rms'])
                  <= 0.5 * np.asarray(m['calibrated']['rms'])), m['denoised']


@pytest.mark.parametrize('method', ['lsq', 'paper'])
def test_every_parameter_within_three_sigma_of_the_drawn_truth(paper, method):
    errs = paper.report['calibration_errors'][method]
    z = np.concatenate([np.asarray(errs[k]['error_over_sigma'], dtype=float).reshape(-1)
                        for k in KEYS])
    assert z.size == 12 and np.all(np.isfinite(z)), z
    assert np.all(z <= 3.0), z


def test_self_diagnosis_turns_about_the_worst_channel_and_ends_ok(paper):
    diag = paper.report['diagnostics']
    assert diag['worst_channel'] == 2 and diag['levels'] == [0, 0, 0]
