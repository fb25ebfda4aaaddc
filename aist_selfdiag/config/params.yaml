# aist_selfdiag default parameters (ROS 2 params-file format).
# `run_all.py --params FILE` overlays a file of the same shape on it. Units follow each name.
# No public source gives AIST-2D's inertia, wheels or sensor datasheets: the values below are
# a documented analog, marked
#   [paper]   taken from or implied by the reference paper,
#   [assumed] chosen for a ~500 kg Earth-observation spacecraft of that class,
#   [datasheet-class] typical of navigation-grade FOGs / star trackers of that class.
#
# Two sides (DESIGN 4a). Everything outside the plant.*, dispersion.* and knowledge.*
# blocks is NOMINAL: what the flight software is told (design inertia, datasheets, nominal
# mounting, orbit, gains). Every node reads it. The plant.* block says how the plant is
# built and dispersion.* how a run's truth is drawn around the nominal values; from them the
# orchestrator draws the run's truth (truth.* values, written to OUT/truth.yaml and given
# only to the plant nodes: dynamics, fog, star_tracker). On-board nodes never see them.
/**:
  ros__parameters:
    # --- knowledge profile -----------------------------------------------------------
    knowledge.profile: realistic    # realistic: the truth drawn per seed around nominal with
                                    # the dispersions below; ideal: the plant is exactly the
                                    # nominal model (the paper's own simulation)

    # --- simulation -------------------------------------------------------------------
    sim.seed: 1                     # master seed; every random stream derives from it
    sim.control_rate_hz: 1.0        # [assumed] controller period 1 s; lockstep handshake rate
    sim.dynamics_substeps: 1        # RK4 sub-steps per sensor step (0.1 s at 10 Hz)
    sim.status_period_s: 50.0       # progress reports from dynamics, simulated seconds
    sim.clock_period_s: 10.0        # /clock period, simulated s (nodes stamp from the data)
    sim.follower_max_lag_s: 20.0    # dynamics waits when a follower (recorder, calibrator,
                                    # noise estimator) lags more than this, simulated s
    sim.follower_status_period_s: 5.0  # followers report progress this often, simulated s
    recorder.order_window_s: 60.0   # the recorder holds messages this long (simulated s) and
                                    # writes them in stamp order; at least twice the lag
                                    # above plus one status period (messages from the
                                    # followers arrive up to about 28 s late)
    sim.lockstep_deadline_s: 30.0   # wall seconds a node may take to answer before the run fails
    sim.follower_batch_ms: 10.0     # followers take their queued messages at most this often,
                                    # wall ms (one wake-up per burst; 0: on every message)
    sim.follower_nice: 10           # followers' CPU priority below the lockstep chain's (nice
                                    # value, SCHED_BATCH; 0 leaves it unchanged)

    # --- spacecraft -------------------------------------------------------------------
    spacecraft.mass_kg: 500.0       # [assumed] AIST-2D is about 530 kg
    # Inertia tensor, row-major, kg m^2 [assumed, small products of inertia]
    spacecraft.inertia: [420.0, -5.0, 3.0, -5.0, 470.0, -4.0, 3.0, -4.0, 330.0]   # design
    spacecraft.initial_attitude_xyzw: [0.0, 0.0, 0.0, 1.0]   # body in ECI at t = 0

    # --- orbit (circular, Keplerian) [paper: 490 km sun-synchronous] ------------------
    orbit.altitude_m: 490000.0
    orbit.inclination_deg: 97.3
    orbit.raan_deg: 0.0
    orbit.arg_latitude0_deg: 0.0
    orbit.epoch_utc: '2024-06-21T10:30:00'   # [assumed] t = 0 (sun, Earth rotation)

    # --- reaction wheels: three, along body X, Y, Z [assumed] --------------------------
    wheels.torque_limit_nm: 0.2     # [assumed] 0.2 N m class wheel
    wheels.momentum_limit_nms: 12.0 # [assumed] 12 N m s class wheel

    # --- fibre-optic gyros: three single-axis FOGs ------------------------------------
    fog.rate_hz: 10.0               # [paper] output rate
    # Nominal sensitive axes e0_i as rows (body frame): FOG i along body axis i
    fog.nominal_axes: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    # Datasheet noise (what the flight software is told):
    fog.bias_instability_deg_h: [0.02, 0.02, 0.02]             # [datasheet-class] 1-sigma
    fog.bias_correlation_time_s: 3600.0                        # Gauss-Markov [assumed]
    fog.arw_deg_rt_h: [0.003, 0.003, 0.003]                    # [datasheet-class]

    # --- star tracker ------------------------------------------------------------------
    star_tracker.rate_hz: 5.0                 # [datasheet-class]
    star_tracker.boresight_body: [0.0, 0.0, 1.0]
    star_tracker.sigma_cross_arcsec: 5.0      # [datasheet-class] 1-sigma across boresight
    star_tracker.sigma_about_arcsec: 30.0     # [datasheet-class] 1-sigma about boresight
    star_tracker.max_rate_deg_s: 2.0          # no valid output above this rate
    star_tracker.latency_s: 0.040             # [datasheet-class] stamp minus exposure mid-time
    star_tracker.noise_rate_scale_deg_s: 1.0  # [datasheet-class] noise law: sigma(w) =
                                              # sigma_0 sqrt(1 + (|w| / this)^2); 0: constant

    # --- attitude controller -----------------------------------------------------------
    controller.natural_frequency_rad_s: 0.1   # [assumed] closed-loop bandwidth
    controller.damping: 0.9
    controller.integral_time_s: 300.0         # [paper: integral correction] time constant
    controller.max_accel_deg_s2: 0.02         # slew acceleration limit (wheel torque bound)
    controller.default_rate_deg_s: 1.0        # [paper] turn rate about 1 deg/s
    controller.calibration_latency_s: 2.0     # a calibration refresh applied at t is flown
                                              # from t + this (the controller waits for it)
    controller.replace_faulty_channels: true  # a withdrawn FOG channel is replaced by the
                                              # star-tracker rate about its axis

    # --- calibrator and self-diagnosis ---------------------------------------------------
    # The calibrators start from the datasheet noise of the FOGs and star tracker above and
    # follow what they measure (formula (11) on their residuals).
    calibrator.result_period_s: 50.0          # /calibration/result while estimating
    calibrator.track_after_apply: true        # once applied, refresh the estimate in use
                                              # every result period (follows bias wander)
    calibrator.diagnostics_period_s: 10.0     # /diagnostics
    calibrator.segment_history_s: 600.0       # how far back a segment may start
    # States of the least-squares calibrator beyond the twelve; false holds a group at its
    # prior mean (not estimated), for comparison.
    calibrator.estimate_time_offset: true     # gyro-star-tracker time offset (stamp lag)
    calibrator.time_offset_prior_sigma_s: 0.02  # [assumed] 1-sigma prior around
                                              # star_tracker.latency_s (the datasheet's)
    calibrator.time_offset_prior_from_datasheet: true  # false: prior mean zero, as for a
                                              # calibrator not told the latency
    calibrator.estimate_asymmetric_scale_factor: true  # per FOG, (k+ - k-) / 2
    calibrator.asymmetric_scale_factor_prior_sigma_ppm: 1000.0  # [assumed] 1-sigma prior
                                              # around zero
    # The adaptive calibration phase (scenario key "adaptive", onboard.turn_planner): each
    # next turn is the one whose predicted sigmas leave the smallest largest ratio
    # sigma / threshold; the phase ends when that ratio is below 1 (or at its budget). The
    # defaults are what quick's six fixed turns reach (synthetic: sigma 6-11 ppm, 0.02
    # deg/h, 1.2-2.1 arcsec, 0.15 ms, 7-11 ppm).
    calibration.adaptive.threshold_scale_factor_ppm: 20.0   # 1-sigma goal, ppm
    calibration.adaptive.threshold_bias_deg_h: 0.1           # 1-sigma goal, deg/h (the
                                              # wander's 0.02 deg/h is a floor no turn moves)
    calibration.adaptive.threshold_misalignment_arcsec: 5.0  # 1-sigma goal, arcsec
    calibration.adaptive.threshold_time_offset_ms: 1.0       # 1-sigma goal, ms; 0: none
    calibration.adaptive.threshold_asymmetric_ppm: 20.0      # 1-sigma goal, ppm; 0: none
    calibration.adaptive.diagonals: false     # also the eight (+-1, +-1, +-1) turn axes
    calibration.adaptive.angles_deg: [60.0, 120.0, 180.0, 270.0, 360.0]  # the candidate
                                              # turn angles of a phase with angle_deg: auto
                                              # (each in (0, 360] deg)
    diagnosis.mismatch_warn_deg_s: 3.0e-4     # |segment mismatch| of a channel for WARN
    diagnosis.mismatch_error_deg_s: 1.5e-3    # ... and for ERROR
    diagnosis.noise_warn_ratio: 1.5           # noise sigma / datasheet sigma for WARN
    diagnosis.noise_error_ratio: 3.0          # ... and for ERROR
    diagnosis.min_segment_s: 20.0             # shorter segments are not judged
    # Sensor faults (fault_detection): a channel found faulty is ERROR from then on and is
    # no longer used for the calibration; detection latency after the fault's start:
    diagnosis.fault_stuck_s: 1.0              # stuck: a reading unchanged this long
                                              # (latency <= this)
    diagnosis.fault_stuck_tolerance: 1.0e-3   # "unchanged": within this x datasheet sigma
    diagnosis.fault_noise_window_s: 10.0      # noise: robust sigma over this window ...
    diagnosis.fault_noise_ratio: 3.0          # ... at least this x the datasheet sigma
                                              # (latency <= window + 0.5 s for a x5 increase)
    diagnosis.fault_jump_window_s: 10.0       # bias jump: mean mismatch per window, window k
                                              # against k - 2 (latency <= 2 windows)
    diagnosis.fault_jump_deg_h: 20.0          # ... a change above this (deg/h) ...
    diagnosis.fault_jump_rate_allowance: 0.01 # ... plus this x the change of the body rate
    diagnosis.st_dropout_s: 5.0               # star tracker ERROR: no valid attitude for
                                              # longer than this (latency <= this)
    calibrator.fault_history_s: 60.0          # how far back a fault's data can be withdrawn

    # --- noise estimator -----------------------------------------------------------------
    noise.estimate_period_s: 10.0             # /noise/estimate
    noise.gravity_gradient_model: true        # the filter models the gravity gradient
    # Stated uncertainties of the flight software's model (1-sigma): what the on-board
    # filter assumes about its own knowledge, NOT the truth (the plant draws its own).
    noise.inertia_rel_sigma: 0.02            # each moment of spacecraft.inertia, relative
    noise.inertia_product_sigma_kgm2: 3.0    # each product of inertia, kg m^2
    noise.wheel_scale_sigma: 0.02            # wheel torque applied/commanded - 1, per wheel
    noise.wheel_friction_sigma_nm: 1.0e-3    # Coulomb friction level, N m
    noise.wheel_friction_band_nms: 5.0e-3    # momentum band of friction reversal, N m s
                                             # (an upper bound)
    noise.wheel_viscous_sigma_per_s: 1.0e-3  # viscous friction change per N m s, N m/(N m s)
    noise.momentum_sigma_nms: 3.5e-4         # one momentum report (speed noise, quantum)
    noise.disturbance_sigma_nm: 1.0e-4       # unmodelled torque (~1e-5 typical, up to 10x)
    noise.disturbance_time_s: 600.0          # its correlation time, s
    noise.disturbance_angle_rad: 1.0         # its correlation over rotation, rad
    noise.variance_min_samples: 100          # formula (11) drives R after this many residuals
    noise.variance_every: 10                 # ... updating R every this many samples

    # --- replay ----------------------------------------------------------------------------
    replay.window_s: 30.0                     # the player stays this far ahead of the
                                              # calibrator, in bag time (flow control)
    replay.max_in_flight: 5000                # ... and has at most this many messages sent
                                              # that the calibrator has not yet received
                                              # (below the data topics' history, 10000)

    # === the plant as built (truth; never given to an on-board node) =====================
    plant.spacecraft.initial_rate_deg_s: [0.05, -0.04, 0.03]   # [paper] small initial rates
    plant.spacecraft.gravity_gradient: true
    plant.wheels.initial_momentum_nms: [0.0, 0.0, 0.0]
    # FOG errors actually built in (what the calibration must find). Chosen so the raw
    # mismatch in 1 deg/s turns is about 0.006 deg/s [paper]; Z the worst channel [paper].
    plant.fog.scale_factor_error: [1.5e-3, -1.0e-3, 2.5e-3]    # dimensionless (1500 ppm ...)
    # alpha_1, beta_1, alpha_2, beta_2, alpha_3, beta_3, rad (1-3 mrad) [assumed]
    plant.fog.misalignment_rad: [1.0e-3, -1.5e-3, 2.0e-3, 1.0e-3, -2.5e-3, 3.0e-3]
    plant.fog.bias_deg_h: [2.0, -3.0, 4.0]                     # [datasheet-class] 2-4 deg/h
    # (k+ - k-) / 2 per FOG: scale factors 100, 80, 120 ppm apart for the two senses [assumed]
    plant.fog.asymmetric_scale_factor: [5.0e-5, -4.0e-5, 6.0e-5]
    # Wheels (realistic profile): friction opposing the wheel's spin, and the reported
    # momentum from wheel-speed sensing (noise, quantisation) [assumed]
    plant.wheels.friction_coulomb_nm: 2.0e-4        # N m, Coulomb part (smoothed near zero)
    plant.wheels.friction_viscous_nm_per_nms: 1.0e-5  # N m per N m s of wheel momentum
    plant.wheels.momentum_noise_nms: 2.0e-4         # 1-sigma white noise on the report
    plant.wheels.momentum_quantum_nms: 1.0e-3       # quantisation step of the report
    # Environment (realistic profile): disturbance torques the on-board model lacks.
    # Geomagnetic field IGRF (ppigrf), density NRLMSIS (pymsis), both tabulated along the
    # orbit; solar pressure with a cylindrical Earth shadow.
    plant.environment.table_step_s: 10.0           # s between tabulated orbit points
    plant.environment.f107_sfu: 150.0              # solar flux (daily and 81-day mean)
    plant.environment.ap: 15.0                     # geomagnetic index for NRLMSIS
    plant.disturbances.drag_area_m2: 2.0           # [assumed] projected area
    plant.disturbances.drag_coefficient: 2.2
    plant.disturbances.srp_area_m2: 3.0            # [assumed] incl. the solar array
    plant.disturbances.srp_reflectivity: 0.3       # (1 + reflectivity) on the pressure

    # === dispersions of the realistic profile: truth drawn per seed around nominal =======
    dispersion.inertia_moment_rel: 0.02            # 1-sigma relative, each principal moment
    dispersion.inertia_product_kgm2: 2.0           # 1-sigma, each product of inertia
    dispersion.wheel_torque_scale: 0.01            # 1-sigma scale error of each wheel
    dispersion.wheel_friction_rel: 0.3             # 1-sigma relative on both friction terms
    dispersion.residual_dipole_am2: 0.3            # 1-sigma residual magnetic dipole per axis
    dispersion.cp_offset_m: 0.05                   # 1-sigma centre-of-pressure offset per axis
    dispersion.fog_arw_rel: 0.2                    # 1-sigma relative, ARW off the datasheet
    dispersion.fog_bias_instability_rel: 0.2       # 1-sigma relative, off the datasheet
    dispersion.star_tracker_noise_rel: 0.2         # 1-sigma relative, both noise terms
    dispersion.star_tracker_latency_s: 0.005       # 1-sigma, s, around star_tracker.latency_s
