# quick's start, then an adaptive calibration phase instead of the fixed turns: each next
# turn is the one the on-board planner (onboard.turn_planner) predicts to leave the smallest
# largest sigma / threshold ratio (thresholds: calibration.adaptive.* in params.yaml); the
# phase ends once every sigma is below its threshold, after max_turns turns or at its budget.
name: quick_adaptive
description: quick's acquisition, then turns chosen on board by what they teach the calibrator.
duration_s: 1400.0
phases:
  - name: acquire
    start_s: 0.0
    end_s: 200.0
  - name: calibrate
    start_s: 200.0
    end_s: 1150.0
    start_delay_s: 10.0
    adaptive: {max_turns: 7, budget_s: 940.0, angle_deg: auto, rate_deg_s: 1.0, dwell_s: 15.0}
  - name: apply
    start_s: 1150.0
    end_s: 1400.0
    start_delay_s: 10.0
    apply_calibration: true
    slews:
      - {kind: return, rate_deg_s: 1.0, dwell_s: 0.0}
