"""What the flight software is told: typed views of the nominal parameters.

Design inertia, the nominal FOG mounting and the datasheet noise of the FOGs and the star
tracker, the wheel limits and the controller's design values. Built from the nominal
parameters only (names outside plant.*, dispersion.*, knowledge.*, truth.*), so nothing
here can carry the plant's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aist_selfdiag.common.units import ARCSEC, DEG, DEG_H, DEG_RT_H
from aist_selfdiag.onboard.control import ControllerParams
from aist_selfdiag.onboard.diagnosis import DiagnosisThresholds
from aist_selfdiag.onboard.faults import FaultThresholds
from aist_selfdiag.onboard.turn_planner import PlannerSettings, Thresholds
from aist_selfdiag.runtime.config import num, vec


@dataclass(frozen=True)
class NominalFog:
    """The FOG triad as the datasheet and the mounting drawing give it."""

    nominal_axes: np.ndarray            # (3, 3) rows e0_i, body frame
    rate_hz: float                      # output rate, Hz
    arw_rad_rt_s: np.ndarray            # (3,) datasheet angle random walk, rad/sqrt(s)
    bias_instability_rad_s: np.ndarray  # (3,) datasheet Gauss-Markov 1-sigma, rad/s
    bias_correlation_time_s: float      # datasheet correlation time, s

    def sigma_per_sample(self, dt_s: float) -> np.ndarray:
        """Datasheet white-noise 1-sigma (3,) of one reading averaged over dt_s, rad/s."""
        return self.arw_rad_rt_s / math.sqrt(dt_s)


@dataclass(frozen=True)
class NominalStarTracker:
    """The star tracker as its datasheet gives it."""

    boresight_body: np.ndarray          # (3,) unit, body frame
    sigma_cross_rad: float              # 1-sigma across the boresight, rad
    sigma_about_rad: float              # 1-sigma about the boresight, rad
    rate_hz: float
    max_rate_rad_s: float               # no solution above this body rate
    latency_s: float = 0.0              # stamp minus exposure mid-time, s
    noise_rate_scale_rad_s: float = 0.0  # w_c of the noise law sigma_0 sqrt(1 + (|w|/w_c)^2)


def nominal_fog(p: dict[str, Any]) -> NominalFog:
    """The nominal FOG view of the parameters."""
    return NominalFog(
        nominal_axes=vec(p, 'fog.nominal_axes', 9).reshape(3, 3),
        rate_hz=num(p, 'fog.rate_hz'),
        arw_rad_rt_s=vec(p, 'fog.arw_deg_rt_h', 3) * DEG_RT_H,
        bias_instability_rad_s=vec(p, 'fog.bias_instability_deg_h', 3) * DEG_H,
        bias_correlation_time_s=num(p, 'fog.bias_correlation_time_s'),
    )


def nominal_star_tracker(p: dict[str, Any]) -> NominalStarTracker:
    """The nominal star-tracker view of the parameters."""
    b = vec(p, 'star_tracker.boresight_body', 3)
    return NominalStarTracker(
        boresight_body=b / np.linalg.norm(b),
        sigma_cross_rad=num(p, 'star_tracker.sigma_cross_arcsec') * ARCSEC,
        sigma_about_rad=num(p, 'star_tracker.sigma_about_arcsec') * ARCSEC,
        rate_hz=num(p, 'star_tracker.rate_hz'),
        max_rate_rad_s=num(p, 'star_tracker.max_rate_deg_s') * DEG,
        latency_s=num(p, 'star_tracker.latency_s'),
        noise_rate_scale_rad_s=num(p, 'star_tracker.noise_rate_scale_deg_s') * DEG,
    )


def lsq_options(p: dict[str, Any]) -> dict[str, Any]:
    """The least-squares calibrator's keyword arguments beyond the datasheet noise: the
    states beyond the twelve (switches and priors; the time offset's prior mean is the
    datasheet latency, or zero with calibrator.time_offset_prior_from_datasheet false) and
    the star tracker's noise law."""
    st = nominal_star_tracker(p)
    return {
        'prior_sigma': {
            'time_offset_s': num(p, 'calibrator.time_offset_prior_sigma_s'),
            'asymmetric_scale_factor':
                num(p, 'calibrator.asymmetric_scale_factor_prior_sigma_ppm') * 1e-6,
        },
        'time_offset_prior_s': (st.latency_s if bool(
            p['calibrator.time_offset_prior_from_datasheet']) else 0.0),
        'st_noise_rate_scale_rad_s': st.noise_rate_scale_rad_s,
        'estimate_time_offset': bool(p['calibrator.estimate_time_offset']),
        'estimate_asymmetric_scale_factor':
            bool(p['calibrator.estimate_asymmetric_scale_factor']),
    }


def design_inertia(p: dict[str, Any]) -> np.ndarray:
    """The design inertia tensor (3, 3), kg m^2, body frame."""
    return vec(p, 'spacecraft.inertia', 9).reshape(3, 3)


def controller_params(p: dict[str, Any]) -> ControllerParams:
    """Attitude controller gains and limits, with the design inertia."""
    return ControllerParams(
        natural_frequency_rad_s=num(p, 'controller.natural_frequency_rad_s'),
        damping=num(p, 'controller.damping'),
        integral_time_s=num(p, 'controller.integral_time_s'),
        max_accel_rad_s2=num(p, 'controller.max_accel_deg_s2') * DEG,
        control_rate_hz=num(p, 'sim.control_rate_hz'),
        torque_limit=num(p, 'wheels.torque_limit_nm'),
        inertia=design_inertia(p),
    )


def diagnosis_thresholds(p: dict[str, Any]) -> DiagnosisThresholds:
    """Self-diagnosis limits from the parameters."""
    return DiagnosisThresholds(
        mismatch_warn_rad_s=num(p, 'diagnosis.mismatch_warn_deg_s') * DEG,
        mismatch_error_rad_s=num(p, 'diagnosis.mismatch_error_deg_s') * DEG,
        noise_warn_ratio=num(p, 'diagnosis.noise_warn_ratio'),
        noise_error_ratio=num(p, 'diagnosis.noise_error_ratio'),
        min_segment_s=num(p, 'diagnosis.min_segment_s'))


def fault_thresholds(p: dict[str, Any]) -> FaultThresholds:
    """Sensor-fault checks from the parameters."""
    return FaultThresholds(
        stuck_s=num(p, 'diagnosis.fault_stuck_s'),
        stuck_tolerance=num(p, 'diagnosis.fault_stuck_tolerance'),
        noise_window_s=num(p, 'diagnosis.fault_noise_window_s'),
        noise_ratio=num(p, 'diagnosis.fault_noise_ratio'),
        mismatch_ratio=num(p, 'diagnosis.noise_warn_ratio'),
        jump_window_s=num(p, 'diagnosis.fault_jump_window_s'),
        jump_rad_s=num(p, 'diagnosis.fault_jump_deg_h') * DEG_H,
        jump_rate_allowance=num(p, 'diagnosis.fault_jump_rate_allowance'),
        st_dropout_s=num(p, 'diagnosis.st_dropout_s'))


def adaptive_thresholds(p: dict[str, Any]) -> Thresholds:
    """The adaptive calibration phase's 1-sigma goals (a zero optional one: no goal)."""
    t_ms = num(p, 'calibration.adaptive.threshold_time_offset_ms')
    a_ppm = num(p, 'calibration.adaptive.threshold_asymmetric_ppm')
    return Thresholds(
        scale_factor_error=num(p, 'calibration.adaptive.threshold_scale_factor_ppm') * 1e-6,
        bias_rad_s=num(p, 'calibration.adaptive.threshold_bias_deg_h') * DEG_H,
        misalignment_rad=num(p, 'calibration.adaptive.threshold_misalignment_arcsec') * ARCSEC,
        time_offset_s=t_ms * 1e-3 if t_ms > 0.0 else None,
        asymmetric_scale_factor=a_ppm * 1e-6 if a_ppm > 0.0 else None)


def planner_settings(p: dict[str, Any]) -> PlannerSettings:
    """What the turn planner knows of the slews and the star tracker (nominal)."""
    st = nominal_star_tracker(p)
    return PlannerSettings(accel_rad_s2=num(p, 'controller.max_accel_deg_s2') * DEG,
                           st_period_s=1.0 / st.rate_hz, st_max_rate_rad_s=st.max_rate_rad_s)


def adaptive_angles_rad(p: dict[str, Any]) -> list[float]:
    """The candidate turn angles (rad) of an adaptive phase with angle_deg: auto."""
    return [float(a) * DEG for a in p['calibration.adaptive.angles_deg']]
