"""Sensor faults in the report: the scenario's events matched with the detections the
self-diagnosis published on /diagnostics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from aist_selfdiag.plant.faults import FaultEvent


# --- the report ---------------------------------------------------------------------------
def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _float(text: str | None) -> float | None:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def detections(diagnostics: Sequence[Any]) -> list[dict[str, Any]]:
    """Every fault the self-diagnosis reported on /diagnostics, first report each, in order.

    FOG channels: (channel 1-3, kind, detected_s, onset_s); star tracker: one per dropout.
    """
    seen: dict[tuple, dict[str, Any]] = {}
    for msg in diagnostics:
        for st in msg.status:
            v = _values(st)
            if st.name.startswith('fog/channel_') and v.get('fault', 'none') != 'none':
                ch = int(st.name.rsplit('_', 1)[1])
                key = ('fog', ch)
                if key not in seen:
                    seen[key] = {'channel': ch, 'kind': v['fault'],
                                 'detected_s': _float(v.get('fault_detected_s')),
                                 'onset_s': _float(v.get('fault_onset_s')),
                                 'statistic': _float(v.get('fault_statistic'))}
            elif st.name == 'star_tracker':
                det = _float(v.get('dropout_detected_s'))
                if det is not None and ('st', det) not in seen:
                    seen[('st', det)] = {'channel': None, 'kind': 'dropout', 'detected_s': det,
                                         'onset_s': _float(v.get('dropout_last_valid_s'))}
    return sorted(seen.values(), key=lambda d: (d['detected_s'] or 0.0))


def warnings(diagnostics: Sequence[Any]) -> list[dict[str, Any]]:
    """Every configuration warning on /diagnostics (first report each): a FOG channel
    noisier than configured from its first window, with the measured and configured ARW."""
    seen: dict[int, dict[str, Any]] = {}
    for msg in diagnostics:
        for st in msg.status:
            if not st.name.startswith('fog/channel_'):
                continue
            v = _values(st)
            ch = int(st.name.rsplit('_', 1)[1])
            if v.get('warning') and ch not in seen:
                seen[ch] = {'channel': ch, 'kind': v['warning'], 't_s': _float(v.get('warning_s')),
                            'ratio': _float(v.get('warning_ratio')),
                            'measured_arw_deg_rt_h': _float(v.get('measured_arw_deg_rt_h')),
                            'configured_arw_deg_rt_h': _float(v.get('configured_arw_deg_rt_h')),
                            'parameter': 'fog.arw_deg_rt_h'}
    return [seen[c] for c in sorted(seen)]


def noise_levels(diagnostics: Sequence[Any]) -> dict[str, Any]:
    """The noise levels the estimators used at the end (the last /diagnostics message)."""
    if not diagnostics:
        return {}
    out: dict[str, Any] = {'arw_in_use_deg_rt_h': [None, None, None]}
    for st in diagnostics[-1].status:
        v = _values(st)
        if st.name.startswith('fog/channel_'):
            out['arw_in_use_deg_rt_h'][int(st.name.rsplit('_', 1)[1]) - 1] = _float(
                v.get('arw_in_use_deg_rt_h'))
        elif st.name == 'star_tracker':
            out['star_tracker_sigma_in_use_arcsec'] = [
                _float(v.get('sigma_cross_in_use_arcsec')),
                _float(v.get('sigma_about_in_use_arcsec'))]
    return out


def warning_line(w: dict[str, Any]) -> str:
    """One line for the user about a configuration warning."""
    return (f"warning: FOG {w['channel']} is {w['ratio']:.1f}x noisier than configured: "
            f"measured ARW {w['measured_arw_deg_rt_h']:.4g} deg/sqrt(h), configured "
            f"{w['configured_arw_deg_rt_h']:.4g} (set {w['parameter']}); the estimators used "
            'the measured level')


def fault_report(events: Sequence[FaultEvent],
                 diagnostics: Sequence[Any]) -> tuple[list[dict], list[dict]]:
    """(each event with its detection time and latency, the detections no event explains).

    A FOG event is matched with its channel's fault report at or after its start; a
    dropout with the star tracker's first dropout report from its start to its end.
    """
    found = detections(diagnostics)
    used: set[int] = set()
    rows = []
    for ev in events:
        row: dict[str, Any] = ev.as_dict()
        row.setdefault('channel', None)
        row['end_s'] = None if math.isinf(ev.end_s) else ev.end_s
        match = None
        for i, d in enumerate(found):
            if i in used or d['channel'] != ev.channel or d['detected_s'] is None:
                continue
            if ev.start_s <= d['detected_s'] and (ev.is_fog or d['detected_s'] <= ev.end_s):
                match = i
                break
        if match is None:
            row.update(detected_s=None, latency_s=None, detected_as=None)
        else:
            used.add(match)
            d = found[match]
            row.update(detected_s=d['detected_s'], latency_s=d['detected_s'] - ev.start_s,
                       detected_as=d['kind'])
        rows.append(row)
    return rows, [d for i, d in enumerate(found) if i not in used]
