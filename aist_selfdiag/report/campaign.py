"""The products of a campaign: the honesty table, NEES, figures and campaign.md.

A run record (runtime.campaign) carries ``calibration`` {method: estimates with ``sigma``}
and ``truth`` (the run's own drawn truth), in the shapes of report.json. Errors are the
estimate minus that run's truth. The runs report a sigma per parameter and no
covariance, so NEES is e^T C^-1 e with C the diagonal of the reported variances: for an
honest estimator its mean over runs is the number of parameters it estimated (12, or 16
with the least squares' time offset and asymmetric scale factors), whatever their
correlations; the 95 % interval quoted for that mean (chi-square with that number times N
degrees of freedom, over N) holds for independent parameters, and correlated errors
widen it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

METHODS = ('lsq', 'paper')
# (record key, unit, factor from SI to unit, key of the truth). The last two are the least
# squares' time offset and asymmetric scale factors: the paper method has none, and records
# made before they existed have none either; both show as not estimated.
PARAMETERS = (
    ('scale_factor_error', 'ppm', 1e6, 'scale_factor_error'),
    ('bias_rad_s', 'deg/h', 180.0 / np.pi * 3600.0, 'bias_rad_s'),
    ('misalignment_rad', 'arcsec', 180.0 / np.pi * 3600.0, 'misalignment_rad'),
    ('time_offset_s', 'ms', 1e3, 'star_tracker_latency_s'),
    ('asymmetric_scale_factor', 'ppm', 1e6, 'asymmetric_scale_factor'),
)
COLORS = {'lsq': 'tab:blue', 'paper': 'tab:orange'}


def parameter_names() -> list[tuple[str, str, float]]:
    """Every (name, unit, factor from SI to unit) in the order of the arrays below: the
    twelve, the time offset and the three asymmetric scale factors."""
    out = []
    for key, unit, k, _truth in PARAMETERS:
        out += [(name, unit, k) for name in _names(key)]
    return out


def _names(key: str) -> list[str]:
    if key == 'misalignment_rad':
        return [f'{a}_{i}' for i in (1, 2, 3) for a in ('alpha', 'beta')]
    if key == 'time_offset_s':
        return ['tau']
    short = {'scale_factor_error': 'dk', 'bias_rad_s': 'b', 'asymmetric_scale_factor': 'a'}[key]
    return [f'{short}_{i}' for i in (1, 2, 3)]


def _flat(x: Any) -> np.ndarray:
    def nan(a):
        if isinstance(a, (list, tuple)):
            return [nan(v) for v in a]
        return np.nan if a is None else a
    return np.asarray(nan(x), dtype=float).reshape(-1)


def _values(d: dict[str, Any], key: str, n: int) -> np.ndarray:
    """d[key] flattened to n values; NaN where absent or null."""
    out = _flat(d.get(key)) if d.get(key) is not None else np.full(n, np.nan)
    return out if out.size == n else np.full(n, np.nan)


def errors_and_sigmas(records: list[dict[str, Any]], method: str
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(errors, sigmas), each (runs, parameters) in SI units; NaN where not estimated (a
    sigma of 0 is a parameter held, not estimated)."""
    err, sig = [], []
    for r in records:
        cal = r['calibration'][method]
        e = np.concatenate([_values(cal, key, len(_names(key)))
                            - _values(r['truth'], truth, len(_names(key)))
                            for key, _u, _k, truth in PARAMETERS])
        s = np.concatenate([_values(cal.get('sigma', {}), key, len(_names(key)))
                            for key, _u, _k, _t in PARAMETERS])
        bad = ~(np.isfinite(e) & np.isfinite(s) & (s > 0))
        e[bad], s[bad] = np.nan, np.nan
        err.append(e)
        sig.append(s)
    shape = (len(records), len(parameter_names()))
    return np.array(err).reshape(shape), np.array(sig).reshape(shape)


def normalised_errors(records: list[dict[str, Any]], method: str) -> dict[str, np.ndarray]:
    """Per parameter name: error / reported sigma over the runs (NaN where not estimated)."""
    err, sig = errors_and_sigmas(records, method)
    return {name: err[:, j] / sig[:, j] for j, (name, _u, _k) in enumerate(parameter_names())}


def honesty(records: list[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """Per parameter, over the runs that estimated it: mean error, spread (sample std of
    the errors), rms reported sigma, spread / rms sigma, the share of errors within 3
    reported sigma, and the mean of (error / sigma)^2 (its NEES, 1 when honest)."""
    err, sig = errors_and_sigmas(records, method)
    rows = []
    for j, (name, unit, k) in enumerate(parameter_names()):
        ok = np.isfinite(err[:, j])
        e, s = err[ok, j], sig[ok, j]
        n = int(ok.sum())
        std = float(np.std(e, ddof=1)) if n > 1 else math.nan
        rms_s = float(np.sqrt(np.mean(s ** 2))) if n else math.nan
        rows.append({
            'parameter': name, 'unit': unit, 'n': n,
            'mean_error': float(np.mean(e) * k) if n else math.nan,
            'std': std * k,
            'rms_sigma': rms_s * k,
            'mean_sigma': float(np.mean(s) * k) if n else math.nan,
            'std_over_sigma': std / rms_s if n > 1 else math.nan,
            'within_3_sigma': float(np.mean(np.abs(e) <= 3.0 * s)) if n else math.nan,
            'nees': float(np.mean((e / s) ** 2)) if n else math.nan,
        })
    return rows


def spread(records: list[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """The honesty rows (the name the Monte Carlo table had)."""
    return honesty(records, method)


def nees(records: list[dict[str, Any]], method: str) -> tuple[np.ndarray, np.ndarray]:
    """Per run: (NEES = sum of (error / sigma)^2 over the parameters it estimated, their
    number). The reported sigmas are the diagonal of C; no covariance is reported."""
    err, sig = errors_and_sigmas(records, method)
    z2 = (err / sig) ** 2
    dof = np.isfinite(z2).sum(axis=1)
    return np.nansum(z2, axis=1), dof


def nees_summary(records: list[dict[str, Any]], method: str) -> dict[str, Any]:
    """Mean NEES over the runs, the mean number of parameters (12 when all are estimated)
    and the 95 % interval of that mean for an honest estimator with independent
    parameters: chi2(dof N) quantiles / N."""
    from scipy.stats import chi2

    values, dof = nees(records, method)
    n = len(values)
    if n == 0:
        return {'runs': 0, 'mean': math.nan, 'dof': math.nan, 'lo': math.nan, 'hi': math.nan}
    total = int(dof.sum())
    return {'runs': n, 'mean': float(np.mean(values)), 'dof': total / n,
            'lo': float(chi2.ppf(0.025, total) / n), 'hi': float(chi2.ppf(0.975, total) / n)}


def format_table(rows: list[dict[str, Any]], method: str, n: int,
                 summary: dict[str, Any] | None = None) -> str:
    """The honesty table of one method, as text."""
    lines = [f'{method}, {n} runs',
             f"{'parameter':<10}{'unit':>8}{'mean err':>11}{'spread':>10}{'rms σ':>10}"
             f"{'spread/σ':>10}{'≤3σ':>7}{'NEES':>7}"]
    for r in rows:
        lines.append(f"{r['parameter']:<10}{r['unit']:>8}{_f(r['mean_error'], '.3f', 11)}"
                     f"{_f(r['std'], '.3f', 10)}{_f(r['rms_sigma'], '.3f', 10)}"
                     f"{_f(r['std_over_sigma'], '.2f', 10)}{_pct(r['within_3_sigma']):>7}"
                     f"{_f(r['nees'], '.2f', 7)}")
    if summary:
        lines.append(nees_line(summary))
    return '\n'.join(lines)


def nees_line(s: dict[str, Any]) -> str:
    """One line: the mean NEES against the number of parameters and its 95 % interval."""
    return (f"NEES over {s['runs']} runs: mean {s['mean']:.2f} for {s['dof']:.3g} parameters "
            f"(honest: 95 % of such means within {s['lo']:.2f}-{s['hi']:.2f})")


def _pct(x: float) -> str:
    return '-' if not math.isfinite(x) else f'{x:.0%}'


def _f(x: float, spec: str, width: int = 0) -> str:
    """A number, or '-' where there is none (a parameter no run estimated)."""
    text = format(x, spec) if math.isfinite(x) else '-'
    return text.rjust(width)


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The honesty table of one method, as a markdown table."""
    out = ['| parameter | unit | runs | mean error | spread | rms σ | spread/σ | within 3σ '
           '| NEES |', '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |']
    for r in rows:
        out.append(f"| {r['parameter']} | {r['unit']} | {r['n']} | "
                   f"{_f(r['mean_error'], '.3f')} | {_f(r['std'], '.3f')} | "
                   f"{_f(r['rms_sigma'], '.3f')} | {_f(r['std_over_sigma'], '.2f')} | "
                   f"{_pct(r['within_3_sigma'])} | {_f(r['nees'], '.2f')} |")
    return '\n'.join(out)


def side_by_side(rows: dict[str, list[dict[str, Any]]]) -> str:
    """Spread/σ and the share within 3σ of both methods, per parameter (markdown)."""
    methods = [m for m in METHODS if m in rows]
    head = '| parameter | ' + ' | '.join(f'{m} spread/σ | {m} within 3σ' for m in methods)
    out = [head + ' |', '| --- |' + ' ---: | ---: |' * len(methods)]
    for j, (name, _u, _k) in enumerate(parameter_names()):
        cells = []
        for m in methods:
            r = rows[m][j]
            cells += [_f(r['std_over_sigma'], '.2f'), _pct(r['within_3_sigma'])]
        out.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(out)


def summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Honesty rows and NEES per method over the given runs (those with estimates)."""
    ok = [r for r in records if r.get('status') == 'ok' and r.get('calibration')]
    out: dict[str, Any] = {'runs': len(ok)}
    for m in METHODS:
        have = [r for r in ok if m in r['calibration']]
        if have:
            out[m] = {'rows': honesty(have, m), 'nees': nees_summary(have, m)}
    return out


def _figure(size=(8.0, 4.5)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def figure_normalised_errors(records: list[dict[str, Any]], path: Path, title: str) -> Path:
    """Histogram of error / reported sigma of every estimated parameter, per method, against
    the standard normal density."""
    fig = _figure()
    ax = fig.add_subplot()
    x = np.linspace(-4, 4, 400)
    ax.plot(x, np.exp(-0.5 * x * x) / np.sqrt(2 * np.pi), 'k-', label='N(0, 1)')
    for m in METHODS:
        have = [r for r in records if m in r['calibration']]
        if not have:
            continue
        z = np.concatenate(list(normalised_errors(have, m).values()))
        z = z[np.isfinite(z)]
        inside = float(np.mean(np.abs(z) <= 3.0)) if len(z) else math.nan
        ax.hist(np.clip(z, -5, 5), bins=40, range=(-5, 5), density=True, alpha=0.45,
                color=COLORS[m], label=f'{m}: {len(z)} errors, {_pct(inside)} within 3σ')
    ax.set_xlabel('error / reported 1σ (clipped to ±5)')
    ax.set_ylabel('density')
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def figure_spread_over_sigma(rows: dict[str, list[dict[str, Any]]], path: Path,
                             title: str) -> Path:
    """Bars of spread / rms reported sigma per parameter and method, with the 0.8-1.25 band."""
    fig = _figure()
    ax = fig.add_subplot()
    names = [name for name, _u, _k in parameter_names()]
    xi = np.arange(len(names))
    methods = [m for m in METHODS if m in rows]
    width = 0.8 / max(1, len(methods))
    for i, m in enumerate(methods):
        ax.bar(xi + (i - (len(methods) - 1) / 2) * width,
               [r['std_over_sigma'] for r in rows[m]], width, color=COLORS[m], label=m)
    ax.axhline(1.0, color='k', lw=1)
    ax.axhspan(0.8, 1.25, color='0.88', zorder=0, label='0.8-1.25')
    ax.set_xticks(xi, names, rotation=45)
    ax.set_ylabel('error spread / rms reported σ')
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def figure_sweep(name: str, values: list[Any], per_value: list[dict[str, Any]], path: Path,
                 title: str) -> Path:
    """Per parameter: the error spread (solid) and the mean reported sigma (dashed) of each
    method against the swept value."""
    names = parameter_names()
    n_rows = -(-len(names) // 3)
    fig = _figure((12.0, 2.75 * n_rows))
    axes = fig.subplots(n_rows, 3).reshape(-1)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    x = np.asarray([float(v) for v in values])
    for j, (pname, unit, _k) in enumerate(names):
        ax = axes[j]
        for m in METHODS:
            if not all(m in s for s in per_value):
                continue
            rows = [s[m]['rows'][j] for s in per_value]
            if not any(r['n'] for r in rows):
                continue  # not estimated by this method
            ax.plot(x, [r['std'] for r in rows], 'o-', color=COLORS[m], label=f'{m} spread')
            ax.plot(x, [r['mean_sigma'] for r in rows], 'x--', color=COLORS[m],
                    label=f'{m} mean σ')
        ax.set_title(f'{pname} ({unit})', fontsize=10)
        ax.set_yscale('log')
        ax.grid(True, which='both', alpha=0.3)
        if j >= len(names) - 3:
            ax.set_xlabel(name)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def write_products(doc: dict[str, Any], out: Path, figures_dir: Path | None = None
                   ) -> dict[str, Any]:
    """campaign.md and the figures of a campaign document (runtime.campaign); returns the
    summary (overall and, for a sweep, per value) and the figure paths."""
    records = [r for r in doc['runs'] if r.get('status') == 'ok']
    figures_dir = Path(figures_dir or out / 'figures')
    figures_dir.mkdir(parents=True, exist_ok=True)
    sweep = doc.get('sweep')
    summary: dict[str, Any] = {'overall': summarise(records), 'figures': []}
    title = f"{doc['scenario']['name']}, {len(records)} runs ({doc['knowledge']})"
    if records:
        summary['figures'].append(str(figure_normalised_errors(
            records, figures_dir / 'campaign_normalised_errors.png',
            f'{title}: normalised errors of every estimated parameter')))
        rows = {m: summary['overall'][m]['rows'] for m in METHODS if m in summary['overall']}
        summary['figures'].append(str(figure_spread_over_sigma(
            rows, figures_dir / 'campaign_spread_over_sigma.png',
            f'{title}: is each reported σ honest?')))
    if sweep:
        per_value = []
        for i, _v in enumerate(sweep['values']):
            per_value.append(summarise([r for r in records if r['value_index'] == i]))
        summary['per_value'] = per_value
        if all(s['runs'] > 1 for s in per_value) and _numeric(sweep['values']):
            slug = sweep['name'].replace('.', '_')
            summary['figures'].append(str(figure_sweep(
                sweep['name'], sweep['values'], per_value,
                figures_dir / f'campaign_sweep_{slug}.png',
                f"{doc['scenario']['name']}: accuracy against {sweep['name']} "
                f"({doc['n_seeds']} seeds per value)")))
    (out / 'campaign.md').write_text(markdown(doc, summary, out))
    return summary


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def markdown(doc: dict[str, Any], summary: dict[str, Any], out: Path) -> str:
    """campaign.md: what ran, the honesty tables, NEES, the sweep and the failed runs."""
    runs = doc['runs']
    ok = [r for r in runs if r.get('status') == 'ok']
    failed = [r for r in runs if r.get('status') == 'failed']
    lines = [f"# Campaign: {doc['scenario']['name']}, {doc['knowledge']} knowledge", '',
             f"{len(doc['plan'])} runs planned, {len(ok)} finished, {len(failed)} failed, "
             f"{len(doc['plan']) - len(runs)} missing. Seeds {doc['seeds'][0]}-"
             f"{doc['seeds'][-1]}" + (f" for each value of `{doc['sweep']['name']}`"
                                      if doc.get('sweep') else '') + '.', '',
             f"Code revision {doc['revision']}. Command: `{' '.join(doc['command'])}`; "
             f"any run K again: `python scripts/monte_carlo.py --rerun K --out {out}`.", '']
    if ok:
        walls = [r['wall_s'] for r in ok]
        lines += [f'Run wall time: median {np.median(walls):.1f} s, '
                  f'max {max(walls):.1f} s; hosts: '
                  + ', '.join(sorted({r['host'] for r in ok})) + '.', '']
    lines += ['Errors are each estimate minus its run\'s own drawn truth; spread is their '
              'sample standard deviation, σ the 1σ each run reports. NEES per run is '
              'e^T C^-1 e over the parameters it estimated, C the diagonal of the '
              'reported variances (the runs report no covariance); honest, its mean is '
              'their number.', '']
    overall = summary['overall']
    for m in METHODS:
        if m in overall:
            lines += [f'## {m}', '', markdown_table(overall[m]['rows']), '',
                      nees_line(overall[m]['nees']), '']
    rows = {m: overall[m]['rows'] for m in METHODS if m in overall}
    if len(rows) == 2:
        lines += ['## Both methods', '', side_by_side(rows), '']
    if summary.get('per_value'):
        name = doc['sweep']['name']
        lines += [f'## Sweep over `{name}`', '']
        for v, s in zip(doc['sweep']['values'], summary['per_value']):
            lines += [f'### {name} = {v} ({s["runs"]} runs)', '']
            for m in METHODS:
                if m in s:
                    lines += [f'{m}:', '', markdown_table(s[m]['rows']), '',
                              nees_line(s[m]['nees']), '']
    for f in summary.get('figures', []):
        p = Path(f)
        rel = p.relative_to(out) if p.is_relative_to(out) else p
        lines += [f'![{p.stem}]({rel})', '']
    if failed:
        lines += ['## Failed runs', '', '| run | seed | exit | reason |',
                  '| ---: | ---: | ---: | --- |']
        for r in failed:
            lines.append(f"| {r['index']} | {r['seed']} | {r['exit_code']} | {r['reason']} |")
        lines.append('')
    return '\n'.join(lines)
