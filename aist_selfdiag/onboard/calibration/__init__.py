"""In-flight calibration of the FOG triad against the star tracker.

Two estimators of the same twelve parameters (scale-factor error dk_i, bias b_i and axis
angles alpha_i, beta_i of each FOG, see common.geometry) with 1-sigma uncertainties:
- LsqCalibrator (lsq): recursive weighted least squares in Kalman form, a
  multiplicative-error attitude filter with the calibration parameters as states;
- PaperCalibrator (paper): the reference paper's interval method, formulas (4)-(10).
SegmentDetector (segments) finds slew and hold intervals in a recording without markers.
"""

from aist_selfdiag.onboard.calibration.estimate import (
    DEFAULT_PRIOR_SIGMA,
    AttitudeRate,
    CalibrationEstimate,
    identity_estimate,
    inv3,
    linear_to_physical,
    physical_to_linear,
    star_tracker_covariance,
)
from aist_selfdiag.onboard.calibration.lsq import LsqCalibrator
from aist_selfdiag.onboard.calibration.paper import PaperCalibrator
from aist_selfdiag.onboard.calibration.segments import SegmentCallback, SegmentDetector

__all__ = [
    'DEFAULT_PRIOR_SIGMA', 'AttitudeRate', 'CalibrationEstimate', 'LsqCalibrator',
    'PaperCalibrator', 'SegmentCallback', 'SegmentDetector', 'identity_estimate', 'inv3',
    'linear_to_physical', 'physical_to_linear', 'star_tracker_covariance',
]
