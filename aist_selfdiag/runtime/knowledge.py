"""The knowledge boundary in the parameters (DESIGN 4a): which names the plant alone may see.

A run's parameters are one flat dict. The names under ``plant.``, ``dispersion.`` and
``knowledge.`` describe how the plant is built and how its truth is drawn; ``truth.`` names
are the drawn truth itself. All of them stay on the plant's side: the orchestrator writes
the nominal rest to ``OUT/params.yaml`` (every node reads it) and the drawn truth to
``OUT/truth.yaml``, in sections for the plant nodes only.
"""

from __future__ import annotations

from typing import Any

TRUTH_PREFIXES = ('plant.', 'dispersion.', 'knowledge.', 'truth.')
PROFILES = ('realistic', 'ideal')
PLANT_NODES = ('dynamics', 'fog', 'star_tracker')
# What the on-board software is told in the ideal profile, where it knows the plant exactly:
# its model's stated uncertainties are zero (the noise filter's; a momentum report needs a
# positive sigma and the unmodelled torque a finite correlation, so these are only tiny),
# and the star tracker, like the ideal plant's, has no latency and a constant noise.
IDEAL_STATEMENT = {
    'noise.inertia_rel_sigma': 0.0, 'noise.inertia_product_sigma_kgm2': 0.0,
    'noise.wheel_scale_sigma': 0.0, 'noise.wheel_friction_sigma_nm': 0.0,
    'noise.wheel_viscous_sigma_per_s': 0.0, 'noise.disturbance_sigma_nm': 0.0,
    'noise.momentum_sigma_nms': 1.0e-9, 'noise.disturbance_time_s': 2.0e7,
    'noise.disturbance_angle_rad': 1.0e12,
    'star_tracker.latency_s': 0.0, 'star_tracker.noise_rate_scale_deg_s': 0.0,
}
ONBOARD_NODES = ('attitude_controller', 'calibrator', 'noise_estimator')


def is_truth_key(name: str) -> bool:
    """True for a parameter that only the plant may see."""
    return name.startswith(TRUTH_PREFIXES)


def nominal_params(params: dict[str, Any]) -> dict[str, Any]:
    """The parameters every node may see: everything but the plant's names."""
    return {k: v for k, v in params.items() if not is_truth_key(k)}


def truth_sections(truth: dict[str, Any], nodes: tuple[str, ...]) -> dict[str, Any]:
    """A ROS params-file document giving the truth to the plant nodes among ``nodes``.

    One section per plant node (not ``/**``), so that in a single-process run the nodes of
    the on-board software, which share the process's arguments, do not receive them.
    """
    return {f'/{n}': {'ros__parameters': dict(truth)} for n in nodes if n in PLANT_NODES}
