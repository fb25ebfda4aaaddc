# The reference paper's scenario (after its Figure 12): 12,000 s of simulated time.
name: paper
description: >-
  Acquire and hold three-axis orientation from small initial rates, programmed turns about
  X, Y and Z (out and back, 1 deg/s), stabilisation, calibration turns about the axis of the
  channel the self-diagnosis finds worst, return to the initial attitude with the
  calibration applied.
duration_s: 12000.0
phases:
  - name: acquire
    start_s: 0.0
    end_s: 7000.0
  - name: turns
    start_s: 7000.0
    end_s: 8500.0
    start_delay_s: 20.0
    slews:
      - {axis: X, angle_deg: 90.0, rate_deg_s: 1.0, dwell_s: 100.0}
      - {axis: X, angle_deg: -90.0, rate_deg_s: 1.0, dwell_s: 100.0}
      - {axis: Y, angle_deg: 90.0, rate_deg_s: 1.0, dwell_s: 100.0}
      - {axis: Y, angle_deg: -90.0, rate_deg_s: 1.0, dwell_s: 100.0}
      - {axis: Z, angle_deg: 90.0, rate_deg_s: 1.0, dwell_s: 100.0}
      - {axis: Z, angle_deg: -90.0, rate_deg_s: 1.0, dwell_s: 100.0}
  - name: stabilise
    start_s: 8500.0
    end_s: 9300.0
  - name: calibrate
    start_s: 9300.0
    end_s: 11100.0
    start_delay_s: 20.0
    # "worst": the axis of the channel the self-diagnosis reports worst at the start of the
    # phase; fallback_axis when no verdict is available.
    fallback_axis: Z
    slews:
      - {axis: worst, angle_deg: 120.0, rate_deg_s: 1.0, dwell_s: 150.0}
      - {axis: worst, angle_deg: -120.0, rate_deg_s: 1.0, dwell_s: 150.0}
      - {axis: worst, angle_deg: 120.0, rate_deg_s: 1.0, dwell_s: 150.0}
      - {axis: worst, angle_deg: -120.0, rate_deg_s: 1.0, dwell_s: 150.0}
      - {axis: worst, angle_deg: 120.0, rate_deg_s: 1.0, dwell_s: 150.0}
  - name: apply
    start_s: 11100.0
    end_s: 12000.0
    start_delay_s: 20.0
    apply_calibration: true
    slews:
      - {kind: return, rate_deg_s: 1.0, dwell_s: 0.0}
