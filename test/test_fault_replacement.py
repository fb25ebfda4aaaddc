"""A frozen FOG in an inertial hold (scenario stuck_fog): the run goes on, the channel is
withdrawn within diagnosis.fault_stuck_s, and the attitude controller, flying on the
star-tracker rate about that axis from then on, keeps the attitude error below 0.05 deg.
(Without the replacement the axis loses its rate damping: README, Sensor faults.)
"""

from __future__ import annotations

import json

from conftest import run_all


def test_stuck_fog_is_replaced_and_the_attitude_held(tmp_path):
    out = tmp_path / 'run'
    proc = run_all('--scenario', 'stuck_fog', '--seed', '3', '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / 'report.json').read_text())
    fault = report['faults'][0]
    assert fault['kind'] == 'fog_stuck' and fault['channel'] == 2
    assert fault['detected_as'] == 'stuck'
    assert 0.0 <= fault['latency_s'] <= 1.0 + 1e-9  # diagnosis.fault_stuck_s
    after = report['attitude_error_deg']['after_fault_fog2']
    assert after["samples"] > 0.9 * (1500.0 - fault["detected_s"])  # at every control instant
    assert after['max'] < 0.05, after
