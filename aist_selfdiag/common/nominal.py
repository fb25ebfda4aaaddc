"""Design values of the AIST-2D analog that both sides start from when no parameters file
is given (the defaults file, config/params.yaml, is the documented source)."""

from __future__ import annotations

import numpy as np


def default_inertia() -> np.ndarray:
    """Assumed AIST-2D-class inertia tensor (kg m^2, body frame): no public value exists."""
    return np.array([[420.0, -5.0, 3.0], [-5.0, 470.0, -4.0], [3.0, -4.0, 330.0]])
