"""The calibrator's messages: its inputs' raw CDR read in one unpack, and its outputs (the
/diagnostics entries, /calibration/result) built from the on-board estimates.

Kept apart from the node (nodes.calibrator), which decides when each is read or sent.
"""

from __future__ import annotations

import struct

import numpy as np

from aist_selfdiag.common.units import ARCSEC
from aist_selfdiag.onboard.calibration import CalibrationEstimate
from aist_selfdiag.onboard.diagnosis import ERROR, OK
from aist_selfdiag.onboard.faults import FaultDetector
from aist_selfdiag.runtime import wire


class FieldReader:
    """stamped_fields for one message type in one unpack: the layout for the last frame_id length
    seen is kept (a replayed bag's messages all have the same)."""

    def __init__(self, field: tuple[int, int], msgtype: str) -> None:
        self.field, self.msgtype = field, msgtype
        self.n = -1
        self.layout: struct.Struct | None = None

    def __call__(self, data: bytes) -> tuple[int, tuple]:
        layout = self.layout
        if layout is not None and len(data) >= layout.size:
            r = layout.unpack_from(data)
            if r[0] == 0 and r[1] == 1 and r[4] == self.n:
                return r[2] * 1_000_000_000 + r[3], r[5:]
        if len(data) >= 16 and data[0] == 0 and data[1] == 1:
            n = int.from_bytes(data[12:16], 'little')
            first, count = self.field
            at = 4 + ((12 + n + 7) & ~7) + first
            self.n, self.layout = n, struct.Struct(f'<BB2xiII{at - 16}x{count}d')
        return stamped_fields(data, self.field, self.msgtype)


def stamped_fields(data: bytes, field: tuple[int, int], msgtype: str) -> tuple[int, tuple]:
    """(stamp ns, values) of a raw Imu (angular velocity) or QuaternionStamped message."""
    got = wire.stamped_floats(data, field)
    if got is not None:
        return got
    msg = wire.deserialize(data, msgtype)
    v = msg.angular_velocity if hasattr(msg, 'angular_velocity') else msg.quaternion
    values = (v.x, v.y, v.z) if hasattr(msg, 'angular_velocity') else (v.x, v.y, v.z, v.w)
    return wire.stamp_ns(msg.header), values


_DIAGNOSTIC_STATUS = wire.TYPES['diagnostic_msgs/msg/DiagnosticStatus']
_KEY_VALUE = wire.TYPES['diagnostic_msgs/msg/KeyValue']


def diagnostic_status(level: int, name: str, message: str, hardware_id: str, values: dict):
    """A diagnostic_msgs/DiagnosticStatus with its values as key/value strings (every
    field given, so built directly rather than from a copied default)."""
    return _DIAGNOSTIC_STATUS(
        level=level, name=name, message=message, hardware_id=hardware_id,
        values=[_KEY_VALUE(key=k, value=value_text(v)) for k, v in values.items()])


def stamp_text(t_ns: int) -> str:
    """Seconds of a stamp, exactly to the millisecond (diagnostics values)."""
    return f'{t_ns // 1_000_000 / 1000:.3f}'


def value_text(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, int):
        return str(v)
    return f'{v:.6g}'


def result_message(est: CalibrationEstimate, t: int, source: str, applied: bool):
    """/calibration/result from an estimate."""
    return wire.make(
        'aist_selfdiag_msgs/msg/CalibrationResult',
        header=wire.Header(stamp=wire.stamp(t), frame_id='fog'),
        method=est.method, source=source, samples=int(est.samples),
        intervals=int(est.intervals),
        scale_factor_error=np.asarray(est.scale_factor_error, float),
        scale_factor_k=np.asarray(est.scale_factor_k, float),
        bias_rad_s=np.asarray(est.bias_rad_s, float),
        misalignment_rad=np.asarray(est.misalignment_rad, float).reshape(-1),
        axes_body=np.asarray(est.axes_body, float).reshape(-1),
        measurement_matrix=np.asarray(est.measurement_matrix, float).reshape(-1),
        sigma_scale_factor_error=np.asarray(est.sigma_scale_factor_error, float),
        sigma_bias_rad_s=np.asarray(est.sigma_bias_rad_s, float),
        sigma_misalignment_rad=np.asarray(est.sigma_misalignment_rad, float).reshape(-1),
        applied=applied,
        time_offset_s=float(est.time_offset_s),
        sigma_time_offset_s=float(est.sigma_time_offset_s),
        asymmetric_scale_factor=np.asarray(est.asymmetric_scale_factor, float),
        sigma_asymmetric_scale_factor=np.asarray(est.sigma_asymmetric_scale_factor, float),
        bias_now_rad_s=np.asarray(est.bias_now_rad_s, float),
        sigma_bias_now_rad_s=np.asarray(est.sigma_bias_now_rad_s, float))


def star_tracker_status(faults: FaultDetector, sigma_in_use: tuple[float, float]):
    """The star tracker's /diagnostics entry: ERROR while no valid attitude has come for too
    long; sigma_in_use (cross, about boresight, rad) is what the least squares uses."""
    now = faults.dropout
    last = faults.dropouts[-1] if faults.dropouts else None
    if now is not None:
        level = ERROR
        message = (f'ERROR: no valid attitude since {stamp_text(now.onset_ns)} s '
                   f'(found at {stamp_text(now.detected_ns)} s)')
    else:
        level = OK
        message = 'OK: valid attitudes' + (
            '' if last is None else f'; last dropout {stamp_text(last.onset_ns)}-'
                                    f'{stamp_text(last.end_ns)} s')
    t_valid = faults.last_valid_ns
    values = {
        'last_valid_s': '' if t_valid is None else stamp_text(t_valid),
        'dropouts': len(faults.dropouts),
        'sigma_cross_in_use_arcsec': sigma_in_use[0] / ARCSEC,
        'sigma_about_in_use_arcsec': sigma_in_use[1] / ARCSEC,
        'dropout_last_valid_s': '' if last is None else stamp_text(last.onset_ns),
        'dropout_detected_s': '' if last is None else stamp_text(last.detected_ns),
        'dropout_end_s': '' if last is None or last.end_ns is None else stamp_text(last.end_ns),
    }
    return diagnostic_status(level, 'star_tracker', message, 'star_tracker', values)
