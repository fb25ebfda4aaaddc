#!/usr/bin/env python3
"""A campaign cut into consecutive sets of seeds: the honesty table of each set.

Each set of N consecutive seeds is a campaign of N runs in its own right (the same runs,
each with its own seed and drawn truth). Per parameter it prints the least squares'
spread/sigma and share within 3 sigma for every set, and the paper method's share within
3 sigma, as a markdown table; bold marks a spread/sigma outside --band.

    python scripts/campaign_subsets.py runs/quick100 --size 20 --band 0.7,1.3
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.report.campaign import summarise  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('campaign', type=Path, help='a campaign folder (its campaign.json)')
    ap.add_argument('--size', type=int, default=20, help='seeds per set (default 20)')
    ap.add_argument('--band', default='0.7,1.3', help='spread/sigma band (default 0.7,1.3)')
    args = ap.parse_args(argv)
    path = args.campaign / 'campaign.json'
    try:
        doc = json.loads(path.read_text())
        lo, hi = (float(x) for x in args.band.split(','))
    except (OSError, ValueError) as exc:
        print(f'campaign_subsets.py: {exc}', file=sys.stderr)
        return 2
    runs = sorted((r for r in doc['runs'] if r.get('status') == 'ok'), key=lambda r: r['seed'])
    sets = [runs[i:i + args.size] for i in range(0, len(runs), args.size)]
    sets = [s for s in sets if len(s) == args.size]
    if not sets:
        print(f'campaign_subsets.py: fewer than {args.size} finished runs in {path}',
              file=sys.stderr)
        return 2
    sums = [summarise(s) for s in sets]
    names = [f'{s[0]["seed"]}–{s[-1]["seed"]}' for s in sets]
    head = ['parameter'] + [f'lsq spread/σ ({n})' for n in names] \
        + [f'lsq ≤3σ ({n})' for n in names] + [f'paper ≤3σ ({n})' for n in names]
    print('| ' + ' | '.join(head) + ' |')
    print('| ' + ' | '.join(['---'] + ['---:'] * (len(head) - 1)) + ' |')
    outside = [0] * len(sets)
    for j, row in enumerate(sums[0]['lsq']['rows']):
        cells = [row['parameter']]
        for k, s in enumerate(sums):
            r = s['lsq']['rows'][j]
            x = r['std_over_sigma']
            bad = math.isfinite(x) and not lo <= x <= hi
            outside[k] += bad
            cells.append(f'**{x:.2f}**' if bad else ('–' if not math.isfinite(x) else f'{x:.2f}'))
        for s in sums:
            w = s['lsq']['rows'][j]['within_3_sigma']
            cells.append('–' if not math.isfinite(w) else f'{100 * w:.0f}%')
        for s in sums:
            rows = s.get('paper', {}).get('rows', [])
            w = rows[j]['within_3_sigma'] if j < len(rows) else math.nan
            cells.append('–' if not math.isfinite(w) else f'{100 * w:.0f}%')
        print('| ' + ' | '.join(cells) + ' |')
    print()
    print('outside ' + f'{lo:g}–{hi:g}: ' + ', '.join(f'{n}: {c}' for n, c in zip(names, outside)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
