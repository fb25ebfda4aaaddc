"""The run's report: report.json's content from the bag and the parameters, and the table."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from aist_selfdiag.bag.streams import Streams, read_streams
from aist_selfdiag.report.faults import fault_report, warning_line, warnings
from aist_selfdiag.report.mismatch import (
    RAD2DEG,
    align,
    mismatch_stats,
    turn_intervals,
)
from aist_selfdiag.report.pointing import attitude_error_deg, pointing_summary
from aist_selfdiag.runtime.config import num, vec

STREAM_TOPICS = {
    '/fog/imu': 'imu',
    '/truth/angular_velocity': 'vector3',
    '/truth/attitude': 'quaternion',
    '/fog/imu_calibrated': 'imu',
    '/fog/rate_filtered': 'imu',
    '/star_tracker/attitude': 'quaternion',
    '/attitude/reference': 'quaternion',
    '/calibration/result': 'messages',
    '/noise/estimate': 'last',
    '/diagnostics': 'last',
}


def calibration_dict(msg: Any) -> dict[str, Any]:
    """A /calibration/result message in the CAL shape of report.json / calibration.json.

    The states beyond the twelve (time_offset_s, asymmetric_scale_factor, and their sigma)
    are added keys, present when the message has them and the method estimates them: a
    message recorded before they existed (a bag's own older definition) gives the twelve
    alone; one held at its prior mean (sigma 0) is listed under 'fixed'."""
    def lst(a, shape=None):
        arr = np.asarray(a, dtype=float)
        if shape:
            arr = arr.reshape(shape)
        return [_clean(x) for x in arr.tolist()] if arr.ndim == 1 else \
            [[_clean(x) for x in row] for row in arr.tolist()]

    out = {
        'method': msg.method, 'source': msg.source, 'samples': int(msg.samples),
        'intervals': int(msg.intervals), 'stamp_s': _stamp_s(msg.header),
        'applied': bool(msg.applied),
        'scale_factor_error': lst(msg.scale_factor_error),
        'scale_factor_K': lst(msg.scale_factor_k),
        'bias_rad_s': lst(msg.bias_rad_s),
        'misalignment_rad': lst(msg.misalignment_rad, (3, 2)),
        'axes_body': lst(msg.axes_body, (3, 3)),
        'measurement_matrix': lst(msg.measurement_matrix, (3, 3)),
        'sigma': {
            'scale_factor_error': lst(msg.sigma_scale_factor_error),
            'bias_rad_s': lst(msg.sigma_bias_rad_s),
            'misalignment_rad': lst(msg.sigma_misalignment_rad, (3, 2)),
        },
    }
    if hasattr(msg, 'bias_now_rad_s'):
        out['bias_now_rad_s'] = lst(msg.bias_now_rad_s)
        out['sigma']['bias_now_rad_s'] = lst(msg.sigma_bias_now_rad_s)
    if hasattr(msg, 'time_offset_s'):
        tau, s_tau = float(msg.time_offset_s), float(msg.sigma_time_offset_s)
        a = np.asarray(msg.asymmetric_scale_factor, dtype=float)
        s_a = np.asarray(msg.sigma_asymmetric_scale_factor, dtype=float)
        if math.isfinite(s_tau) or np.isfinite(s_a).any():  # the method has the states
            out['time_offset_s'] = _clean(tau)
            out['asymmetric_scale_factor'] = lst(a)
            out['sigma']['time_offset_s'] = _clean(s_tau)
            out['sigma']['asymmetric_scale_factor'] = lst(s_a)
            out['fixed'] = ((['time_offset_s'] if s_tau == 0.0 else [])
                            + (['asymmetric_scale_factor'] if np.all(s_a == 0.0) else []))
    out['not_estimated'] = not_estimated(out)
    return out


def not_estimated(cal: dict[str, Any]) -> list[str]:
    """Names of a CAL record's parameters without a value (the data did not observe them)."""
    names = []
    for key in ('scale_factor_error', 'bias_rad_s'):
        names += [f'{key}[{i}]' for i, v in enumerate(cal[key]) if v is None]
    for i, row in enumerate(cal['misalignment_rad']):
        names += [f'misalignment_rad[{i}][{j}]' for j, v in enumerate(row) if v is None]
    if 'time_offset_s' in cal and cal['time_offset_s'] is None:
        names.append('time_offset_s')
    if 'asymmetric_scale_factor' in cal:
        names += [f'asymmetric_scale_factor[{i}]'
                  for i, v in enumerate(cal['asymmetric_scale_factor']) if v is None]
    return names


def _clean(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _stamp_s(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def errors_against_truth(cal: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """Estimate minus truth, with |error| / sigma, per parameter (the time offset against
    the drawn star-tracker latency)."""
    out: dict[str, Any] = {}
    keys = [k for k in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad',
                        'time_offset_s', 'asymmetric_scale_factor') if k in cal]
    for key in keys:
        true_key = 'star_tracker_latency_s' if key == 'time_offset_s' else key
        if true_key not in truth:
            continue
        est = np.asarray(_nan(cal[key]), dtype=float)
        tru = np.asarray(truth[true_key], dtype=float)
        sig = np.asarray(_nan(cal['sigma'][key]), dtype=float)
        err = est - tru
        out[key] = {'error': _lists(err), 'sigma': _lists(sig),
                    'error_over_sigma': _lists(np.abs(err) / sig)}
    return out


def _nan(a):
    if isinstance(a, list):
        return [_nan(x) for x in a]
    return math.nan if a is None else a


def _lists(a: np.ndarray):
    if np.ndim(a) == 0:
        return _clean(float(a))
    return [_clean(x) if np.ndim(x) == 0 else [_clean(y) for y in x] for x in a.tolist()]


def stage_mismatch(streams: Streams, topic: str, window: tuple[float, float],
                   nominal: np.ndarray | None = None) -> dict[str, Any]:
    """Mismatch of one stage's body rate against the truth over a window, deg/s."""
    t_s, v = streams.get(topic)
    t_true, w_true = streams.get('/truth/angular_velocity')
    ia, ib = align(t_s, t_true)
    body = v[ia] if nominal is None else np.linalg.solve(nominal, v[ia].T).T
    return mismatch_stats(t_s[ia], body - w_true[ib], window,
                          turn_intervals(streams.phases, *window))


def build_report(bag: Path, params: dict[str, Any], truth_params: dict[str, Any], scenario,
                 wall_time_s: float,
                 counts: dict[str, Any], phases: list[dict],
                 verdicts: list[dict] | None = None) -> dict[str, Any]:
    """Everything report.json holds for a live run (truth_params: the drawn truth.*)."""
    from aist_selfdiag.plant.truth import truth_summary

    streams = read_streams(bag, STREAM_TOPICS)
    nominal = vec(params, 'fog.nominal_axes', 9).reshape(3, 3)
    full = (0.0, scenario.duration_s)
    apply_t = next((p.start_s for p in scenario.phases if p.apply_calibration), None)
    post = (apply_t, scenario.duration_s) if apply_t is not None else full
    mismatch = {'raw': stage_mismatch(streams, '/fog/imu', full, nominal)}
    if streams.get('/fog/imu_calibrated')[0].size:
        mismatch['calibrated'] = stage_mismatch(streams, '/fog/imu_calibrated', post)
    if streams.get('/fog/rate_filtered')[0].size:
        mismatch['denoised'] = stage_mismatch(streams, '/fog/rate_filtered', post)
    truth = truth_summary({**params, **truth_params})
    report: dict[str, Any] = {
        'scenario': scenario.name,
        'knowledge': truth['profile'],
        'seed': int(params['sim.seed']),
        'sim_time_s': scenario.duration_s,
        'wall_time_s': wall_time_s,
        'real_time_factor': scenario.duration_s / wall_time_s if wall_time_s > 0 else None,
        'truth': truth,
        'mismatch_deg_s': mismatch,
    }
    results = streams.messages.get('/calibration/result', [])
    final = {}
    for msg in results:
        final[msg.method] = msg  # the last of each method is the run's result
    if final:
        report['calibration'] = {m: calibration_dict(msg) for m, msg in final.items()}
        report['calibration_errors'] = {m: errors_against_truth(c, truth)
                                        for m, c in report['calibration'].items()}
        applied = [calibration_dict(m) for m in results if m.applied and m.method == 'lsq']
        if applied:
            report['calibration_applied'] = applied[0]
    noise = streams.messages.get('/noise/estimate', [])
    report['noise'] = noise_summary(streams, noise, params, full)
    if report['noise']:
        report['noise']['truth_check'] = noise_truth_check(report['noise'], truth)
    diags = streams.messages.get('/diagnostics', [])
    report['diagnostics'] = diagnostics_summary(diags, verdicts or [])
    faults, unexplained = fault_report(getattr(scenario, 'faults', ()), diags)
    report['faults'] = faults
    report['unexplained_fault_detections'] = unexplained
    report['warnings'] = warnings(diags)
    report['attitude_error_deg'] = pointing(streams, scenario.duration_s, post, faults)
    report['phases'] = phases
    report['segments'] = streams.phases
    report['messages'] = streams.counts
    report['published'] = counts.get('published', {})
    report['_streams'] = streams
    return report


def pointing(streams: Streams, duration_s: float, post: tuple[float, float],
             faults: list[dict]) -> dict[str, Any]:
    """The attitude error against the controller's reference: over the run, after the
    calibration is applied, and after each FOG fault's detection (the channel withdrawn)."""
    t_ref, q_ref = streams.get('/attitude/reference')
    t_true, q_true = streams.get('/truth/attitude')
    if not t_ref.size or not t_true.size:
        return {}
    t_s, err = attitude_error_deg(t_ref, q_ref, t_true, q_true)
    windows = {'calibrated': post} if post != (0.0, duration_s) else {}
    for f in faults:
        if f.get('channel') and f.get('detected_s') is not None:
            windows[f"after_fault_fog{f['channel']}"] = (f['detected_s'], duration_s)
    return pointing_summary(t_s, err, duration_s, windows)


def noise_summary(streams: Streams, noise_msgs: list, params: dict[str, Any],
                  window: tuple[float, float]) -> dict[str, Any]:
    """Formula (11)'s last estimate, and ARW and bias instability from flight data only.

    The ARW and bias instability use the raw readings (/fog/imu), the star-tracker attitudes
    and the longest hold of /maneuver/phase, with the nominal parameters (FOG axes, the bias
    correlation time, the star tracker's datasheet noise and boresight): no truth
    (onboard.allan.flight_allan). window (s) is the run's; the hold lies inside it.
    """
    from aist_selfdiag.common.units import ARCSEC
    from aist_selfdiag.onboard.allan import flight_allan

    out: dict[str, Any] = {}
    if noise_msgs:
        last = noise_msgs[-1]
        out['mean_rad_s'] = [_clean(x) for x in np.asarray(last.mean_rad_s).tolist()]
        out['variance_rad2_s2'] = [_clean(x) for x in
                                   np.asarray(last.variance_rad2_s2).tolist()]
        out['sigma_rad_s'] = [_clean(x) for x in np.asarray(last.sigma_rad_s).tolist()]
        out['samples'] = int(last.samples)
    hold = _longest_hold(streams.phases)
    t_fog, reading = streams.get('/fog/imu')
    t_st, q_st = streams.get('/star_tracker/attitude')
    if hold is None or not t_fog.size or not t_st.size:
        return out
    hold = (max(hold[0], window[0]), min(hold[1], window[1]))
    allan = flight_allan(
        t_fog, reading, t_st, q_st, vec(params, 'fog.nominal_axes', 9).reshape(3, 3), hold,
        num(params, 'star_tracker.sigma_cross_arcsec') * ARCSEC,
        num(params, 'star_tracker.sigma_about_arcsec') * ARCSEC,
        vec(params, 'star_tracker.boresight_body', 3),
        num(params, 'fog.bias_correlation_time_s'))
    if allan['used_window_s'] is None:
        return out
    out['allan_window_s'] = [float(x) for x in allan['used_window_s']]
    out['allan_hold_s'] = [float(x) for x in hold]
    out['allan_method'] = ('ARW: readings alone, Allan variance at the shortest taus; '
                           'bias instability: Gauss-Markov 1-sigma from the modified Allan '
                           'variance of gyro angle minus star-tracker angle')
    out['interval_level'] = allan['ci']
    out['arw_deg_rt_h'] = _lists(np.asarray(allan['arw_deg_rt_h']))
    out['arw_interval_deg_rt_h'] = _lists(np.asarray(allan['arw_interval_deg_rt_h']))
    out['bias_instability_deg_h'] = _lists(np.asarray(allan['bias_instability_deg_h']))
    out['bias_instability_interval_deg_h'] = _lists(
        np.asarray(allan['bias_instability_interval_deg_h']))
    out['bias_tau_s'] = allan['tau_bias_s']
    out['bias_correlation_time_s'] = allan['bias_correlation_time_s']
    out['bias_edf'] = _lists(np.asarray(allan['edf_bias']))
    out['star_tracker_sigma_arcsec'] = _lists(np.asarray(allan['st_sigma_rad']) / ARCSEC)
    out['star_tracker_sigma_datasheet_arcsec'] = _lists(
        np.asarray(allan['st_sigma_datasheet_rad']) / ARCSEC)
    out['_allan'] = allan
    return out


def noise_truth_check(noise: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """The flight ARW and bias instability against the simulated truth (for the report only)."""
    from aist_selfdiag.common.units import DEG_H, DEG_RT_H

    out: dict[str, Any] = {}
    for key, ikey, tkey, unit in (
            ('arw_deg_rt_h', 'arw_interval_deg_rt_h', 'arw_rad_rt_s', DEG_RT_H),
            ('bias_instability_deg_h', 'bias_instability_interval_deg_h',
             'bias_instability_rad_s', DEG_H)):
        if key not in noise or tkey not in truth:
            continue
        tru = np.asarray(truth[tkey], dtype=float) * np.ones(3) / unit
        est = np.asarray(_nan(noise[key]), dtype=float)
        iv = np.asarray(_nan(noise[ikey]), dtype=float)
        with np.errstate(divide='ignore', invalid='ignore'):
            ratio = est / tru - 1.0  # None where the truth is 0 or there is no estimate
        out[key] = {
            'truth': _lists(tru),
            'error_ratio': _lists(ratio),
            'truth_in_interval': [bool(lo <= t <= hi) if np.isfinite(lo + hi) else None
                                  for t, (lo, hi) in zip(tru, iv)],
        }
    return out


def _longest_hold(segments: list[dict]) -> tuple[float, float] | None:
    holds = [(s['t_start'], s['t_end']) for s in segments if s['segment'] == 'hold']
    return max(holds, key=lambda h: h[1] - h[0]) if holds else None


def diagnostics_summary(diags: list, verdicts: list[dict]) -> dict[str, Any]:
    """The first verdict that chose the calibration axis, and the levels at the end."""
    out: dict[str, Any] = {'verdicts': verdicts}
    if verdicts:
        out['worst_channel'] = verdicts[0]['worst_channel']
        out['levels_before_calibration'] = verdicts[0]['levels']
    if diags:
        last = diags[-1]
        fogs = [s for s in last.status if s.name.startswith('fog/')]
        out['levels'] = [_level(s.level) for s in fogs]
        out['level_names'] = [['OK', 'WARN', 'ERROR', 'STALE'][lv] for lv in out['levels']]
        out['final_values'] = [{kv.key: kv.value for kv in s.values} for s in fogs]
        for s in last.status:
            if s.name == 'star_tracker':
                out['star_tracker_level'] = _level(s.level)
                out['star_tracker_values'] = {kv.key: kv.value for kv in s.values}
    return out


def _level(v) -> int:
    if isinstance(v, (bytes, bytearray)):
        return int.from_bytes(v, 'little')
    return int(v)


def public(report: dict[str, Any]) -> dict[str, Any]:
    """The report without in-memory helpers (for JSON)."""
    out = {k: v for k, v in report.items() if not k.startswith('_')}
    if 'noise' in out:
        out['noise'] = {k: v for k, v in out['noise'].items() if not k.startswith('_')}
    return out


def table(report: dict[str, Any]) -> str:
    """The end-of-run table: mismatch per stage, estimates against truth."""
    rtf = report.get('real_time_factor')
    lines = [
        f"scenario {report['scenario']}, seed {report['seed']}: "
        f"{report['sim_time_s']:.0f} sim s in {report['wall_time_s']:.1f} wall s, "
        f"real-time factor {rtf:.0f}x" if rtf else '',
        '',
        f"{'mismatch (deg/s)':<32}{'X':>11}{'Y':>11}{'Z':>11}   window (s)",
    ]
    for stage, st in report['mismatch_deg_s'].items():
        w = st['window_s']
        for label, key in (('rms', 'rms'), ('max |.|', 'max_abs'),
                           ('turn |mean| max', 'turn_mean_abs_max')):
            vals = ''.join(f'{v:11.2e}' if v is not None else f"{'-':>11}" for v in st[key])
            lines.append(f"{stage + ' ' + label:<32}{vals}   {w[0]:.0f}-{w[1]:.0f}")
    cal = report.get('calibration', {})
    if cal:
        lines += ['', *estimate_rows(cal, ('X', 'Y', 'Z'), report['truth'])]
    diag = report.get('diagnostics', {})
    att = report.get('attitude_error_deg') or {}
    if att:
        lines += ['', f"{'attitude error (deg)':<32}{'rms':>11}{'max':>11}   window (s)"]
        for name, st in att.items():
            if st['rms'] is None:
                continue
            w = st['window_s']
            lines.append(f"{name.replace('_', ' '):<32}{st['rms']:11.2e}{st['max']:11.2e}"
                         f"   {w[0]:.0f}-{w[1]:.0f}")
    if 'level_names' in diag:
        before = diag.get('levels_before_calibration')
        names = ['OK', 'WARN', 'ERROR', 'STALE']
        lines += ['', 'self-diagnosis: ' + (
            f"before calibration {[names[lv] for lv in before]}, worst channel "
            f"{'XYZ'[diag['worst_channel']]}; " if before else '')
            + f"at the end {diag['level_names']}"]
    for w in report.get('warnings', []):
        lines += ['', warning_line(w)]
    if report.get('faults') or report.get('unexplained_fault_detections'):
        lines += ['', f"{'sensor fault':<34}{'start (s)':>10}{'found (s)':>11}{'latency (s)':>13}"
                      '   found as']
        for f in report.get('faults', []):
            what = f['kind'] + (f" FOG {f['channel']}" if f.get('channel') else '')
            found = f.get('detected_s')
            lines.append(f"{what:<34}{f['start_s']:>10.1f}"
                         + (f"{found:>11.1f}{f['latency_s']:>13.1f}   {f['detected_as']}"
                            if found is not None else f"{'-':>11}{'-':>13}   not found"))
        for d in report.get('unexplained_fault_detections', []):
            what = (f"{d['kind']} FOG {d['channel']}" if d.get('channel')
                    else 'star tracker dropout')
            lines.append(f"{what:<34}{'-':>10}{d['detected_s']:>11.1f}{'-':>13}"
                         '   not a scenario event')
    return '\n'.join(lines)


ESTIMATE_ROWS = (('scale factor error (ppm)', 'scale_factor_error', 1e6, None),
                 ('bias (deg/h)', 'bias_rad_s', RAD2DEG * 3600.0, None),
                 ('alpha (arcsec)', 'misalignment_rad', RAD2DEG * 3600.0, 0),
                 ('beta (arcsec)', 'misalignment_rad', RAD2DEG * 3600.0, 1))
# The states beyond the twelve: (label, key, scale, the truth's key); shown for the methods
# that have them (lsq), the time offset (one value) in the first column.
NEW_STATE_ROWS = (('time offset (ms)', 'time_offset_s', 1e3, 'star_tracker_latency_s'),
                  ('asym SF (ppm)', 'asymmetric_scale_factor', 1e6, 'asymmetric_scale_factor'))


def estimate_rows(cal: dict[str, Any], columns: tuple[str, str, str],
                  truth: dict[str, Any] | None = None) -> list[str]:
    """Table lines of the estimates (±1σ) per method, with the truth's line when known."""
    lines = [f"{'estimate (±1σ)':<32}" + ''.join(f'{c:>17}' for c in columns)]
    for label, key, k, col in ESTIMATE_ROWS:
        pick = (lambda v: v) if col is None else (lambda v, c=col: [r[c] for r in v])
        if truth is not None:
            lines.append(f"{'truth ' + label:<32}" + ''.join(
                f'{v * k:17.2f}' for v in pick(truth[key])))
        for method in ('paper', 'lsq'):
            if method in cal:
                est, sig = pick(cal[method][key]), pick(cal[method]['sigma'][key])
                lines.append(f"{method + ' ' + label:<32}" + ''.join(
                    _pm(e, s_, k) for e, s_ in zip(est, sig)))
    for label, key, k, true_key in NEW_STATE_ROWS:
        methods = [m for m in ('paper', 'lsq') if key in cal.get(m, {})]
        if not methods:
            continue
        if truth is not None and true_key in truth:
            vals = np.atleast_1d(np.asarray(truth[true_key], dtype=float))
            lines.append(f"{'truth ' + label:<32}" + ''.join(f'{v * k:17.2f}' for v in vals))
        for method in methods:
            est, sig = cal[method][key], cal[method]['sigma'][key]
            est, sig = (est, sig) if isinstance(est, list) else ([est], [sig])
            lines.append(f"{method + ' ' + label:<32}" + ''.join(
                _pm(e, s_, k) for e, s_ in zip(est, sig)))
    return lines


def _pm(e, s, k) -> str:
    if e is None:
        return f"{'not estimated':>17}"
    if s is None:
        return f'{e * k:17.2f}'
    if s == 0.0:  # held at its prior mean, not estimated
        return f'{e * k:9.2f} fixed'.rjust(17)
    return f'{e * k:10.2f} ±{s * k:5.2f}'.rjust(17)


def print_table(report: dict[str, Any], out: Path, figures: bool = True) -> None:
    """Print the table, where everything went."""
    total = sum(report['messages'].values())
    print(table(report))
    print(f"\nmessages recorded: {total} on {len(report['messages'])} topics"
          f"\noutput: {out}/ (bag/, report.json, report.md{', figures/' if figures else ''})")


def markdown(report: dict[str, Any], figures: list[Path], out: Path) -> str:
    """report.md: the table, the estimates against truth, the noise, the figures."""
    lines = [f"# aist_selfdiag run: scenario {report['scenario']}, seed {report['seed']}", '',
             '```', table(report), '```', '']
    noise = report.get('noise', {})
    if noise:
        lines += ['## Noise', '']
        level = noise.get('interval_level')
        rows = [('formula (11) sigma (deg/s)', noise.get('sigma_rad_s'), None, RAD2DEG),
                ('ARW (deg/√h)', noise.get('arw_deg_rt_h'),
                 noise.get('arw_interval_deg_rt_h'), 1.0),
                ('bias instability, GM 1σ (deg/h)', noise.get('bias_instability_deg_h'),
                 noise.get('bias_instability_interval_deg_h'), 1.0)]
        lines += ['| quantity | X | Y | Z |', '| --- | --- | --- | --- |']
        for label, vals, ivs, k in rows:
            if vals:
                cells = [f'{v * k:.3g}' if v is not None else '-' for v in vals]
                if ivs:
                    cells = [c + (f' [{iv[0] * k:.3g}, {iv[1] * k:.3g}]'
                                  if iv[0] is not None and iv[1] is not None else '')
                             for c, iv in zip(cells, ivs)]
                lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
        check = noise.get('truth_check', {})
        for key, label in (('arw_deg_rt_h', 'truth ARW (deg/√h)'),
                           ('bias_instability_deg_h', 'truth bias instability (deg/h)')):
            if key in check:
                lines.append(f'| {label} | ' + ' | '.join(
                    f'{v:.3g}' for v in check[key]['truth']) + ' |')
        if noise.get('allan_window_s'):
            w, tau = noise['allan_window_s'], noise.get('bias_tau_s')
            tc = noise.get('bias_correlation_time_s', float('nan'))
            bias = (f'bias instability from the modified Allan variance of gyro angle minus '
                    f'star-tracker angle at τ = {tau:.0f} s, as the Gauss-Markov σ with the '
                    f'datasheet correlation time {tc:.0f} s' if tau else
                    f'no bias instability (the hold is shorter than a quarter of the '
                    f'correlation time {tc:.0f} s)')
            lines += ['', f'Flight data only, hold {w[0]:.0f}–{w[1]:.0f} s: ARW from the raw '
                      f'readings at the shortest averaging times; {bias}'
                      + (f'; intervals {100 * level:.0f} %.' if level else '.')
                      + ' The truth rows are the simulation\'s, for checking.']
        lines.append('')
    errs = report.get('calibration_errors', {})
    if errs:
        lines += ['## Estimates against truth (|error| / reported 1σ)', '',
                  '| method | parameter | X | Y | Z |', '| --- | --- | --- | --- | --- |']
        for method, e in errs.items():
            for key in ('scale_factor_error', 'bias_rad_s'):
                r = e[key]['error_over_sigma']
                lines.append(f'| {method} | {key} | ' + ' | '.join(
                    f'{v:.2f}' if v is not None else '-' for v in r) + ' |')
            r = e['misalignment_rad']['error_over_sigma']
            for j, ang in enumerate(('alpha', 'beta')):
                lines.append(f'| {method} | {ang} | ' + ' | '.join(
                    f'{row[j]:.2f}' if row[j] is not None else '-' for row in r) + ' |')
            if 'time_offset_s' in e:
                v = e['time_offset_s']['error_over_sigma']
                lines.append(f'| {method} | time_offset_s | '
                             + (f'{v:.2f}' if v is not None else '-') + ' | | |')
            if 'asymmetric_scale_factor' in e:
                r = e['asymmetric_scale_factor']['error_over_sigma']
                lines.append(f'| {method} | asymmetric_scale_factor | ' + ' | '.join(
                    f'{v:.2f}' if v is not None else '-' for v in r) + ' |')
        lines.append('')
    if figures:
        lines += ['## Figures', '']
        for f in figures:
            lines.append(f'![{f.stem}]({f.relative_to(out).as_posix()})')
        lines.append('')
    return '\n'.join(lines)
