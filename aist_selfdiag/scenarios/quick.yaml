# The paper scenario's phases compressed into about 1,500 s, for tests and demos.
name: quick
description: The phases of the paper scenario, shorter holds and 60 deg turns.
duration_s: 1560.0
phases:
  - name: acquire
    start_s: 0.0
    end_s: 200.0
  - name: turns
    start_s: 200.0
    end_s: 970.0
    start_delay_s: 10.0
    slews:
      - {axis: X, angle_deg: 60.0, rate_deg_s: 1.0, dwell_s: 15.0}
      - {axis: X, angle_deg: -60.0, rate_deg_s: 1.0, dwell_s: 15.0}
      - {axis: Y, angle_deg: 60.0, rate_deg_s: 1.0, dwell_s: 15.0}
      - {axis: Y, angle_deg: -60.0, rate_deg_s: 1.0, dwell_s: 15.0}
      - {axis: Z, angle_deg: 60.0, rate_deg_s: 1.0, dwell_s: 15.0}
      - {axis: Z, angle_deg: -60.0, rate_deg_s: 1.0, dwell_s: 15.0}
  - name: stabilise
    start_s: 970.0
    end_s: 1020.0
  - name: calibrate
    start_s: 1020.0
    end_s: 1400.0
    start_delay_s: 10.0
    fallback_axis: Z
    slews:
      - {axis: worst, angle_deg: 60.0, rate_deg_s: 1.0, dwell_s: 10.0}
      - {axis: worst, angle_deg: -60.0, rate_deg_s: 1.0, dwell_s: 10.0}
      - {axis: worst, angle_deg: 60.0, rate_deg_s: 1.0, dwell_s: 10.0}
  - name: apply
    start_s: 1400.0
    end_s: 1560.0
    start_delay_s: 10.0
    apply_calibration: true
    slews:
      - {kind: return, rate_deg_s: 1.0, dwell_s: 0.0}
