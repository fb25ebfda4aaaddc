# A FOG that freezes during an inertial hold: FOG 2 (body Y) reads 0 from 400 s on. The
# self-diagnosis withdraws it within diagnosis.fault_stuck_s and the attitude controller
# flies on the star-tracker rate about Y from then on (controller.replace_faulty_channels).
name: stuck_fog
description: >-
  Acquire and hold the initial attitude; FOG 2 stuck at zero from 400 s; hold to 1500 s.
duration_s: 1500.0
phases:
  - name: hold
    start_s: 0.0
    end_s: 1500.0
faults:
  - {kind: fog_stuck, channel: 2, start_s: 400.0, value_deg_s: 0.0}
