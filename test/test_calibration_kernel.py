"""The calibrators' compiled kernels (_kernel.c) against their numpy forms in lsq.py and
paper.py.

Each kernel function is checked against the numpy form on random states (1e-12 relative:
the same arithmetic, differing only in the order of a few sums), and a whole run of the
filter with the kernel against the same run in numpy, within the 1e-9 relative that the
per-sample forms are held to (test_block_forms). Bad buffers raise ValueError, not a
crash. No ROS; a few seconds.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from test_block_forms import (
    NEW_STATES,
    _run,
    assert_estimates_equal,
    events,
    feed_with_segments,
    lsq,
    paper,
)

from aist_selfdiag.onboard.calibration import kernel as kernel_module
from aist_selfdiag.onboard.calibration.lsq import NX
from aist_selfdiag.onboard.calibration.paper import _Anchor

kernel = kernel_module.compiled
TIGHT = 1e-12
REL = 1e-9


def test_the_kernel_is_built():
    """`make venv` builds it; without it every run would take the slower numpy forms."""
    assert kernel is not None


def _close(a, b, rel) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= rel * max(np.abs(a).max(), 1e-300)))


def _filter_midway(seed: int):
    """A filter part-way through the synthetic run, with some steps accumulated since its
    last covariance step (random accumulated terms on top, so every entry matters)."""
    rng = np.random.default_rng(seed)
    cal = lsq(**NEW_STATES)
    r = _run_data()
    j = 0
    tg, ts = r['t_gyro_ns'], r['t_st_ns']
    for i in range(3000):
        while j < len(ts) and ts[j] <= tg[i]:
            cal.add_star_tracker(int(ts[j]), r['q_st'][j])
            j += 1
        cal.add_gyro(int(tg[i]), r['readings'][i], r['dt_s'])
    cal._p += rng.normal(0.0, 1e-4, 16)  # every parameter non-zero
    cal._gm += rng.normal(0.0, 1e-7, 3)
    cal._refresh()
    for _ in range(5):
        cal._acc_r.append(tuple(rng.normal(0.0, 1.0, 9)))
        cal._acc_w.append(tuple(rng.normal(0.0, 0.01, 7)))
    cal._r_dq = tuple(rng.normal(0.0, 1.0, 9))
    cal._span += 0.05
    return cal, rng


_DATA: dict = {}


def _run_data() -> dict:
    if not _DATA:
        _DATA.update(_run())
    return _DATA


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed', [1, 2, 3])
def test_propagate_equals_the_numpy_form(seed):
    cal, _ = _filter_midway(seed)
    ref = copy.deepcopy(cal)
    span = cal._span
    decay = np.exp(-span / cal._tau_b)
    kernel.propagate(cal._P, cal._r_dq, cal._acc_r, cal._acc_w, cal._wfull, cal._noise,
                     cal._gm, cal._gm_var, decay, span)
    ref._propagate_numpy(span, decay)
    assert _close(ref._P, cal._P, TIGHT)
    assert np.array_equal(cal._P, cal._P.T)  # symmetric by construction
    assert _close(ref._gm, cal._gm, TIGHT)


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed', [1, 2, 3])
def test_update_equals_the_numpy_form(seed):
    cal, rng = _filter_midway(seed)
    cal._propagate()
    ref = copy.deepcopy(cal)
    w = rng.normal(0.0, 0.02, 3).tolist()
    z = rng.normal(0.0, 3e-5, 3).tolist()
    grow2 = 1.0 + float(rng.uniform(0.0, 2.0))
    innov, pred = kernel.update(cal._P, w, z, cal._r_st, grow2, cal._st_frame, cal._dx)
    innov_ref, pred_ref, dx_ref = ref._update_numpy(w, z, grow2)
    assert _close(ref._P, cal._P, TIGHT)
    assert _close(dx_ref, cal._dx, TIGHT)
    assert _close(innov_ref, innov, TIGHT)
    assert _close(pred_ref, pred, TIGHT)


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed', [1, 2, 3])
def test_refresh_equals_the_numpy_form(seed):
    cal, _ = _filter_midway(seed)
    ref = copy.deepcopy(cal)
    cal._wfull[:] = np.nan  # every entry the kernel owns must be written
    ref._refresh_numpy()
    cal._refresh()
    owned = ~np.isnan(cal._wfull)
    assert _close(ref._wfull[owned], cal._wfull[owned], TIGHT)
    # what it does not write is what the numpy form leaves at zero
    assert np.all(ref._wfull[~owned] == 0.0)
    assert _close(ref._gi, cal._gi, TIGHT)
    assert _close(ref._noise, cal._noise, TIGHT)
    assert ref._b == cal._b and ref._a == cal._a


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed, asymmetric', [(1, True), (2, True), (3, False)])
def test_step_equals_the_python_form_exactly(seed, asymmetric, monkeypatch):
    """kernel.step does _step's scalar arithmetic in the same order: after twenty steps
    of random readings and spans, the same doubles as the Python form."""
    cal, rng = _filter_midway(seed)
    if not asymmetric:
        cal._p[13:16] = 0.0
        cal._refresh()
    assert cal._asym_on == asymmetric
    ref = copy.deepcopy(cal)
    steps = [(rng.normal(0.0, 0.02, 3).tolist(), float(rng.uniform(0.01, 0.2)))
             for _ in range(20)]
    t = 10**12
    for y, span in steps:
        t += round(span * 1e9)
        cal._step(y, span, t)
    monkeypatch.setattr(kernel_module, 'compiled', None)
    t = 10**12
    for y, span in steps:
        t += round(span * 1e9)
        ref._step(y, span, t)
    assert list(cal._dq) == list(ref._dq)
    assert list(cal._r_dq) == list(ref._r_dq)
    assert [list(r) for r in cal._acc_r] == [list(r) for r in ref._acc_r]
    assert [list(r) for r in cal._acc_w] == [list(r) for r in ref._acc_w]
    assert cal._wa == ref._wa and cal._wb == ref._wb and cal._span == ref._span
    assert cal._dq != [0.0, 0.0, 0.0, 1.0]


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed', [1, 2, 3])
def test_fix_equals_the_numpy_form_of_the_whole_update(seed, monkeypatch):
    """kernel.fix (the residual, the update, the reset and the refresh in one call)
    against _update in numpy on the same filter: every quantity it writes."""
    cal, rng = _filter_midway(seed)
    cal._propagate()
    cal._span, cal._acc_r, cal._acc_w = 0.0, [], []
    cal._wa = (cal._wb[0] - 100_000_000, rng.normal(0.0, 0.02, 3).tolist())  # a lag rate
    ref = copy.deepcopy(cal)
    # the attitude the star tracker shows: the filter's own, off by some 10 arcsec
    q = np.array(ref._q0) + np.r_[rng.normal(0.0, 3e-5, 3), 0.0]
    q = (q / np.linalg.norm(q)).tolist()
    before = cal.updates
    p_before = cal._p.copy()
    cal._update(q)
    monkeypatch.setattr(kernel_module, 'compiled', None)
    ref._update(q)
    for name in ('_P', '_p', '_gm', '_q0', '_gi', '_b', '_wfull', '_noise'):
        assert _close(getattr(ref, name), getattr(cal, name), TIGHT), name
    assert _close(ref._a, cal._a, TIGHT) and ref._asym_on == cal._asym_on
    assert _close(ref._innovations, cal._innovations, TIGHT)
    assert _close(ref._predicted_sum, cal._predicted_sum, TIGHT)
    assert ref.updates == cal.updates == before + 1
    assert not np.array_equal(cal._p, p_before)  # the fix moved the state


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('options, exclude_at_s', [({}, None), (NEW_STATES, 90.0)],
                         ids=['plain', 'effects-excluded'])
def test_a_whole_run_equals_the_numpy_run(options, exclude_at_s, monkeypatch):
    """The estimates and sigma of a whole run with the kernel against numpy alone."""
    r = _run_data()

    def feed() -> object:
        cal = lsq(**options)
        tg, ts = r['t_gyro_ns'], r['t_st_ns']
        j = 0
        for i in range(len(tg)):
            if exclude_at_s is not None and tg[i] == int(exclude_at_s * 1e9):
                cal.exclude_channel(1)
            while j < len(ts) and ts[j] <= tg[i]:
                cal.add_star_tracker(int(ts[j]), r['q_st'][j])
                j += 1
            cal.add_gyro(int(tg[i]), r['readings'][i], r['dt_s'])
        return cal

    with_kernel = feed()
    monkeypatch.setattr(kernel_module, 'compiled', None)
    numpy_only = feed()
    assert with_kernel.updates == numpy_only.updates > 300
    a, b = with_kernel.estimate(), numpy_only.estimate()
    for name in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad', 'time_offset_s',
                 'asymmetric_scale_factor', 'sigma_scale_factor_error', 'sigma_bias_rad_s',
                 'sigma_misalignment_rad', 'sigma_time_offset_s'):
        assert _close(getattr(b, name), getattr(a, name), REL), name
    assert _close(numpy_only._P, with_kernel._P, REL)
    assert _close(numpy_only.attitude, with_kernel.attitude, REL)


@pytest.mark.skipif(kernel is None, reason='kernel not built')
@pytest.mark.parametrize('seed', [1, 2, 3])
@pytest.mark.parametrize('angle', [1e-6, 3e-3, 0.5])  # either side of the series' 1e-4
def test_anchor_equals_the_numpy_form(seed, angle):
    rng = np.random.default_rng(seed)
    est = paper()
    r = rng.normal(size=3)
    r *= angle / np.linalg.norm(r)
    j_in = rng.normal(size=(3, 3))
    p_prev = rng.normal(size=(3, 3))
    p_prev = p_prev @ p_prev.T
    prev = _Anchor(0, [0.0, 0.0, 0.0, 1.0], np.zeros(3), 0, np.zeros(3), j_in, p_prev, 0)
    ref = copy.copy(prev)
    jr = np.empty((3, 3))
    j_out, pp = np.empty((3, 3)), np.empty((3, 3))
    kernel.anchor(r, j_in, p_prev, est._r_st, jr, j_out, pp)
    jr_ref = est._anchor_numpy(ref, r)
    assert _close(jr_ref, jr, TIGHT)
    assert _close(ref.j_out, j_out, TIGHT)
    assert _close(ref.p, pp, TIGHT)


@pytest.mark.skipif(kernel is None, reason='kernel not built')
def test_a_whole_paper_run_equals_the_numpy_run(monkeypatch):
    """The paper method's intervals and estimates with the kernel against numpy alone
    (with a channel excluded part-way)."""
    r = _run_data()
    evs = events(r, seed=1)

    def run_paper():
        est = paper()
        feed_with_segments(est, evs, r, exclude_at_s=90.0)
        return est

    with_kernel = run_paper()
    monkeypatch.setattr(kernel_module, 'compiled', None)
    numpy_only = run_paper()
    assert with_kernel.estimate().intervals >= 5
    assert_estimates_equal(with_kernel, numpy_only)


@pytest.mark.skipif(kernel is None, reason='kernel not built')
def test_bad_buffers_raise_value_error():
    p = np.zeros((NX, NX))
    dx = np.zeros(NX)
    f = np.eye(3)
    with pytest.raises(ValueError, match='P'):
        kernel.update(np.zeros((NX, NX - 1)), [0.0] * 3, [0.0] * 3, f, 1.0, f, dx)
    with pytest.raises(ValueError, match='w'):
        kernel.update(p, [0.0] * 2, [0.0] * 3, f, 1.0, f, dx)
    with pytest.raises(ValueError, match='float64'):
        kernel.update(p.astype(np.float32), [0.0] * 3, [0.0] * 3, f, 1.0, f, dx)
    with pytest.raises(ValueError, match='acc_r'):
        kernel.propagate(p, [0.0] * 9, [[0.0] * 9], [], np.zeros((21, 16)), f, np.zeros(3),
                         np.zeros(3), 1.0, 1.0)
    with pytest.raises(ValueError, match='wfull'):
        kernel.refresh(np.zeros(16), np.eye(3), np.zeros((9, 12)), np.zeros((4, 12)),
                       np.ones(3), np.zeros((21, 15)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match='p'):
        kernel.anchor([0.0] * 3, f, f, f, np.empty((3, 3)), np.empty((3, 3)), np.empty(8))
    with pytest.raises((ValueError, BufferError, TypeError)):
        kernel.update(p[:, ::2], [0.0] * 3, [0.0] * 3, f, 1.0, f, dx)  # not contiguous

