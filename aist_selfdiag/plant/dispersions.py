"""A run's truth, drawn around the nominal values (DESIGN 4a knowledge profiles).

``realistic``: per seed (the random stream RandomStream.DISPERSION of the master seed),
- inertia: each principal moment of the design tensor off by dispersion.inertia_moment_rel
  (1-sigma, relative) and each product of inertia by dispersion.inertia_product_kgm2
  (redrawn until the tensor is positive definite and obeys the triangle inequality);
- wheels: a torque scale error per wheel (dispersion.wheel_torque_scale), friction
  (plant.wheels.* scaled by a lognormal factor, dispersion.wheel_friction_rel), the
  momentum report's noise and quantisation (plant.wheels.*);
- disturbances the on-board model lacks: a residual magnetic dipole (each axis
  dispersion.residual_dipole_am2 1-sigma) and a centre-of-pressure offset (each axis
  dispersion.cp_offset_m) for drag and solar pressure, with the plant.disturbances.* areas;
- instrument noise off the datasheet: ARW and bias instability per FOG and the star
  tracker's two noise terms, each times a lognormal factor exp(sigma z) (sigma the
  dispersion.*_rel value, about +-20 % 1-sigma);
- the star tracker's latency (stamp minus exposure mid-time) around its datasheet value,
  dispersion.star_tracker_latency_s 1-sigma, and its noise growing with the body rate by
  the datasheet's law; the FOGs' asymmetric scale factors plant.fog.asymmetric_scale_factor.
``ideal``: the paper's own simulation, the plant is the nominal model: design inertia,
perfect wheels and momentum report, no disturbance but the gravity gradient (which the
flight software models), the datasheet noise, no star-tracker latency nor rate-dependent
noise, symmetric scale factors.
In both, the FOG errors to calibrate are plant.fog.* and the initial state plant.spacecraft.*.

draw_truth returns the flat truth.* names the plant nodes read (plant.truth).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aist_selfdiag.runtime.config import ConfigError, RandomStream, num, seed_sequence, vec
from aist_selfdiag.runtime.knowledge import PROFILES

MAX_INERTIA_DRAWS = 100


def _lognormal(rng: np.random.Generator, rel: float, n: int | None = None):
    z = rng.standard_normal(n)
    return np.exp(rel * z)


def _inertia(rng: np.random.Generator, j0: np.ndarray, moment_rel: float,
             product_kgm2: float) -> np.ndarray:
    """The design tensor with its principal moments and products of inertia dispersed."""
    for _ in range(MAX_INERTIA_DRAWS):
        z_m = rng.standard_normal(3)
        z_p = rng.standard_normal(3)
        j = j0.copy()
        for i in range(3):
            j[i, i] = j0[i, i] * (1.0 + moment_rel * z_m[i])
        for k, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            j[a, b] = j[b, a] = j0[a, b] + product_kgm2 * z_p[k]
        m = np.linalg.eigvalsh(j)
        if m[0] > 0.0 and m[2] <= m[0] + m[1]:
            return j
    raise ConfigError('dispersion.inertia_*: no physical inertia tensor drawn in '
                      f'{MAX_INERTIA_DRAWS} tries; reduce the dispersions')


def draw_truth(p: dict[str, Any], profile: str | None = None) -> dict[str, Any]:
    """The truth.* parameters of a run: the plant as built, drawn for its seed."""
    profile = str(profile or p.get('knowledge.profile', 'realistic'))
    if profile not in PROFILES:
        raise ConfigError(f'knowledge profile must be one of {", ".join(PROFILES)}, '
                          f'not {profile!r}')
    j0 = vec(p, 'spacecraft.inertia', 9).reshape(3, 3)
    arw = vec(p, 'fog.arw_deg_rt_h', 3)
    bi = vec(p, 'fog.bias_instability_deg_h', 3)
    st_cross = num(p, 'star_tracker.sigma_cross_arcsec')
    st_about = num(p, 'star_tracker.sigma_about_arcsec')
    truth: dict[str, Any] = {
        'truth.profile': profile,
        'truth.spacecraft.initial_rate_deg_s': vec(p, 'plant.spacecraft.initial_rate_deg_s', 3),
        'truth.spacecraft.gravity_gradient': bool(p['plant.spacecraft.gravity_gradient']),
        'truth.wheels.initial_momentum_nms': vec(p, 'plant.wheels.initial_momentum_nms', 3),
        'truth.fog.scale_factor_error': vec(p, 'plant.fog.scale_factor_error', 3),
        'truth.fog.misalignment_rad': vec(p, 'plant.fog.misalignment_rad', 6),
        'truth.fog.bias_deg_h': vec(p, 'plant.fog.bias_deg_h', 3),
        'truth.fog.bias_correlation_time_s': num(p, 'fog.bias_correlation_time_s'),
        'truth.environment.table_step_s': num(p, 'plant.environment.table_step_s'),
        'truth.environment.f107_sfu': num(p, 'plant.environment.f107_sfu'),
        'truth.environment.ap': num(p, 'plant.environment.ap'),
        'truth.disturbances.drag_area_m2': num(p, 'plant.disturbances.drag_area_m2'),
        'truth.disturbances.drag_coefficient': num(p, 'plant.disturbances.drag_coefficient'),
        'truth.disturbances.srp_area_m2': num(p, 'plant.disturbances.srp_area_m2'),
        'truth.disturbances.srp_reflectivity': num(p, 'plant.disturbances.srp_reflectivity'),
    }
    if profile == 'ideal':
        truth.update({
            'truth.spacecraft.inertia': j0.reshape(-1),
            'truth.wheels.torque_scale_error': np.zeros(3),
            'truth.wheels.friction_coulomb_nm': np.zeros(3),
            'truth.wheels.friction_viscous_nm_per_nms': np.zeros(3),
            'truth.wheels.momentum_noise_nms': 0.0,
            'truth.wheels.momentum_quantum_nms': 0.0,
            'truth.disturbances.enabled': False,
            'truth.disturbances.residual_dipole_am2': np.zeros(3),
            'truth.disturbances.cp_offset_m': np.zeros(3),
            'truth.fog.arw_deg_rt_h': arw,
            'truth.fog.bias_instability_deg_h': bi,
            'truth.star_tracker.sigma_cross_arcsec': st_cross,
            'truth.star_tracker.sigma_about_arcsec': st_about,
            'truth.star_tracker.latency_s': 0.0,
            'truth.star_tracker.noise_rate_scale_deg_s': 0.0,
            'truth.fog.asymmetric_scale_factor': np.zeros(3),
        })
        return _plain(truth)
    rng = np.random.default_rng(seed_sequence(p, RandomStream.DISPERSION))
    # Always the same draws in the same order, so one dispersion's value does not depend on
    # whether another is zero.
    inertia = _inertia(rng, j0, num(p, 'dispersion.inertia_moment_rel'),
                       num(p, 'dispersion.inertia_product_kgm2'))
    scale = num(p, 'dispersion.wheel_torque_scale') * rng.standard_normal(3)
    friction = _lognormal(rng, num(p, 'dispersion.wheel_friction_rel'), 3)
    dipole = num(p, 'dispersion.residual_dipole_am2') * rng.standard_normal(3)
    cp = num(p, 'dispersion.cp_offset_m') * rng.standard_normal(3)
    arw_f = _lognormal(rng, num(p, 'dispersion.fog_arw_rel'), 3)
    bi_f = _lognormal(rng, num(p, 'dispersion.fog_bias_instability_rel'), 3)
    st_f = _lognormal(rng, num(p, 'dispersion.star_tracker_noise_rel'), 2)
    latency = num(p, 'star_tracker.latency_s') + num(p, 'dispersion.star_tracker_latency_s') \
        * float(rng.standard_normal())
    truth.update({
        'truth.spacecraft.inertia': inertia.reshape(-1),
        'truth.wheels.torque_scale_error': scale,
        'truth.wheels.friction_coulomb_nm': num(p, 'plant.wheels.friction_coulomb_nm') * friction,
        'truth.wheels.friction_viscous_nm_per_nms':
            num(p, 'plant.wheels.friction_viscous_nm_per_nms') * friction,
        'truth.wheels.momentum_noise_nms': num(p, 'plant.wheels.momentum_noise_nms'),
        'truth.wheels.momentum_quantum_nms': num(p, 'plant.wheels.momentum_quantum_nms'),
        'truth.disturbances.enabled': True,
        'truth.disturbances.residual_dipole_am2': dipole,
        'truth.disturbances.cp_offset_m': cp,
        'truth.fog.arw_deg_rt_h': arw * arw_f,
        'truth.fog.bias_instability_deg_h': bi * bi_f,
        'truth.star_tracker.sigma_cross_arcsec': st_cross * float(st_f[0]),
        'truth.star_tracker.sigma_about_arcsec': st_about * float(st_f[1]),
        'truth.star_tracker.latency_s': max(latency, 0.0),
        'truth.star_tracker.noise_rate_scale_deg_s':
            num(p, 'star_tracker.noise_rate_scale_deg_s'),
        'truth.fog.asymmetric_scale_factor': vec(p, 'plant.fog.asymmetric_scale_factor', 3),
    })
    return _plain(truth)


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    """Lists of floats instead of arrays (a ROS parameter file's values)."""
    return {k: (v.astype(float).tolist() if isinstance(v, np.ndarray) else v)
            for k, v in d.items()}
