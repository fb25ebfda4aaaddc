"""Self-diagnosis in the live graph: the worst channel chooses the calibration turn."""

from __future__ import annotations

import json

from conftest import run_all

OVERLAY = """/**:
  ros__parameters:
    plant.fog.scale_factor_error: [4.0e-3, 5.0e-4, 8.0e-4]
    plant.fog.misalignment_rad: [2.0e-4, -2.0e-4, 2.0e-4, 2.0e-4, -2.0e-4, 2.0e-4]
    plant.fog.bias_deg_h: [3.0, -1.0, 1.0]
"""


def test_worst_channel_by_parameters_is_flagged_turned_about_and_ok_after(tmp_path):
    overlay = tmp_path / 'x_worst.yaml'
    overlay.write_text(OVERLAY)
    out = tmp_path / 'run'
    proc = run_all('--scenario', 'quick', '--seed', '3', '--params', str(overlay),
                   '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / 'report.json').read_text())
    diag = report['diagnostics']
    before = diag['verdicts'][0]
    assert before['worst_channel'] == 0
    assert before['levels'][0] >= 1          # WARN or ERROR before calibration
    calibrate = [p for p in report['phases'] if p['name'] == 'calibrate'][0]
    assert calibrate['slew_axes_body'] and all(
        ax == [1.0, 0.0, 0.0] for ax in calibrate['slew_axes_body'])
    turns = [s for s in report['segments'] if s['phase'] == 'calibrate'
             and s['segment'] == 'slew']
    assert turns and all(abs(s['axis_body'][0]) == 1.0 for s in turns)
    assert diag['levels'] == [0, 0, 0], diag
