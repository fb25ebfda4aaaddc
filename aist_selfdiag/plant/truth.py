"""The plant's view of a run's parameters: the drawn truth (truth.*) over the nominal values.

The plant nodes read the nominal parameters (params.yaml) and the drawn truth
(truth.yaml, plant.dispersions); these builders turn both into the models' parameter
objects, and truth_summary into report.json's ``truth``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from aist_selfdiag.common.geometry import sensitive_axes
from aist_selfdiag.common.units import ARCSEC, DEG, DEG_H, DEG_RT_H
from aist_selfdiag.plant.disturbances import DisturbanceParams
from aist_selfdiag.plant.fog import FogParams
from aist_selfdiag.plant.wheels import WheelParams
from aist_selfdiag.runtime.config import num, vec

if TYPE_CHECKING:  # these load scipy's Rotation, which the report process does without
    from aist_selfdiag.plant.dynamics import SpacecraftParams
    from aist_selfdiag.plant.star_tracker import StarTrackerParams


def spacecraft_truth(p: dict[str, Any]) -> SpacecraftParams:
    """Rigid body (true inertia), wheels' limits and the orbit."""
    from aist_selfdiag.plant.dynamics import SpacecraftParams

    return SpacecraftParams(
        inertia=vec(p, 'truth.spacecraft.inertia', 9).reshape(3, 3),
        wheel_axes=np.eye(3),
        wheel_torque_limit=num(p, 'wheels.torque_limit_nm'),
        wheel_momentum_limit=num(p, 'wheels.momentum_limit_nms'),
        orbit_altitude_m=num(p, 'orbit.altitude_m'),
        orbit_inclination_rad=num(p, 'orbit.inclination_deg') * DEG,
        orbit_raan_rad=num(p, 'orbit.raan_deg') * DEG,
        orbit_arg_lat0_rad=num(p, 'orbit.arg_latitude0_deg') * DEG,
        gravity_gradient=bool(p['truth.spacecraft.gravity_gradient']),
    )


def wheel_truth(p: dict[str, Any]) -> WheelParams:
    """The wheels' scale errors, friction and momentum report."""
    return WheelParams(
        torque_scale_error=vec(p, 'truth.wheels.torque_scale_error', 3),
        friction_coulomb_nm=vec(p, 'truth.wheels.friction_coulomb_nm', 3),
        friction_viscous_nm_per_nms=vec(p, 'truth.wheels.friction_viscous_nm_per_nms', 3),
        momentum_noise_nms=num(p, 'truth.wheels.momentum_noise_nms'),
        momentum_quantum_nms=num(p, 'truth.wheels.momentum_quantum_nms'),
    )


def disturbance_truth(p: dict[str, Any]) -> DisturbanceParams | None:
    """The disturbance properties, None when the plant has none (ideal profile)."""
    if not bool(p['truth.disturbances.enabled']):
        return None
    return DisturbanceParams(
        residual_dipole_am2=vec(p, 'truth.disturbances.residual_dipole_am2', 3),
        cp_offset_m=vec(p, 'truth.disturbances.cp_offset_m', 3),
        drag_area_m2=num(p, 'truth.disturbances.drag_area_m2'),
        drag_coefficient=num(p, 'truth.disturbances.drag_coefficient'),
        srp_area_m2=num(p, 'truth.disturbances.srp_area_m2'),
        srp_reflectivity=num(p, 'truth.disturbances.srp_reflectivity'),
    )


def fog_truth(p: dict[str, Any]) -> FogParams:
    """The three FOGs as built: errors and noise actually simulated."""
    return FogParams(
        nominal_axes=vec(p, 'fog.nominal_axes', 9).reshape(3, 3),
        scale_factor_error=vec(p, 'truth.fog.scale_factor_error', 3),
        misalignment_rad=vec(p, 'truth.fog.misalignment_rad', 6).reshape(3, 2),
        bias_rad_s=vec(p, 'truth.fog.bias_deg_h', 3) * DEG_H,
        bias_instability_rad_s=vec(p, 'truth.fog.bias_instability_deg_h', 3) * DEG_H,
        bias_correlation_time_s=num(p, 'truth.fog.bias_correlation_time_s'),
        arw_rad_rt_s=vec(p, 'truth.fog.arw_deg_rt_h', 3) * DEG_RT_H,
        rate_hz=num(p, 'fog.rate_hz'),
        asymmetric_scale_factor=vec(p, 'truth.fog.asymmetric_scale_factor', 3),
    )


def star_tracker_truth(p: dict[str, Any]) -> StarTrackerParams:
    """The star tracker as built: its true noise, the nominal mounting and rate limit."""
    from aist_selfdiag.plant.star_tracker import StarTrackerParams

    b = vec(p, 'star_tracker.boresight_body', 3)
    return StarTrackerParams(
        boresight_body=b / np.linalg.norm(b),
        sigma_cross_rad=num(p, 'truth.star_tracker.sigma_cross_arcsec') * ARCSEC,
        sigma_about_rad=num(p, 'truth.star_tracker.sigma_about_arcsec') * ARCSEC,
        rate_hz=num(p, 'star_tracker.rate_hz'),
        max_rate_rad_s=num(p, 'star_tracker.max_rate_deg_s') * DEG,
        noise_rate_scale_rad_s=num(p, 'truth.star_tracker.noise_rate_scale_deg_s') * DEG,
        latency_s=num(p, 'truth.star_tracker.latency_s'),
    )


def truth_summary(p: dict[str, Any]) -> dict[str, Any]:
    """report.json's ``truth``: every drawn value, in SI units and the report's shape."""
    f = fog_truth(p)
    w = wheel_truth(p)
    d = disturbance_truth(p)
    out: dict[str, Any] = {
        'profile': str(p.get('truth.profile', '')),
        'scale_factor_error': f.scale_factor_error.tolist(),
        'bias_rad_s': f.bias_rad_s.tolist(),
        'axes_body': sensitive_axes(f.nominal_axes, f.misalignment_rad).tolist(),
        'misalignment_rad': f.misalignment_rad.tolist(),
        'bias_instability_rad_s': f.bias_instability_rad_s.tolist(),
        'bias_instability_deg_h': (f.bias_instability_rad_s / DEG_H).tolist(),
        'arw_rad_rt_s': f.arw_rad_rt_s.tolist(),
        'arw_deg_rt_h': (f.arw_rad_rt_s / DEG_RT_H).tolist(),
        'noise_sigma_rad_s': (f.arw_rad_rt_s * math.sqrt(f.rate_hz)).tolist(),
        'asymmetric_scale_factor': f.asymmetric_scale_factor.tolist(),
        'star_tracker_latency_s': num(p, 'truth.star_tracker.latency_s'),
        'star_tracker_noise_rate_scale_rad_s':
            num(p, 'truth.star_tracker.noise_rate_scale_deg_s') * DEG,
        'star_tracker_sigma_cross_rad': num(p, 'truth.star_tracker.sigma_cross_arcsec') * ARCSEC,
        'star_tracker_sigma_about_rad': num(p, 'truth.star_tracker.sigma_about_arcsec') * ARCSEC,
        'inertia_kgm2': vec(p, 'truth.spacecraft.inertia', 9).reshape(3, 3).tolist(),
        'initial_rate_rad_s': (vec(p, 'truth.spacecraft.initial_rate_deg_s', 3) * DEG).tolist(),
        'wheel_torque_scale_error': w.torque_scale_error.tolist(),
        'wheel_friction_coulomb_nm': w.friction_coulomb_nm.tolist(),
        'wheel_friction_viscous_nm_per_nms': w.friction_viscous_nm_per_nms.tolist(),
        'wheel_momentum_noise_nms': w.momentum_noise_nms,
        'wheel_momentum_quantum_nms': w.momentum_quantum_nms,
        'disturbances': None if d is None else {
            'residual_dipole_am2': d.residual_dipole_am2.tolist(),
            'cp_offset_m': d.cp_offset_m.tolist(),
            'drag_area_m2': d.drag_area_m2, 'drag_coefficient': d.drag_coefficient,
            'srp_area_m2': d.srp_area_m2, 'srp_reflectivity': d.srp_reflectivity,
        },
    }
    return out
