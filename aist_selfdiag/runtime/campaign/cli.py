"""The campaign command (scripts/monte_carlo.py): options, --resume, --rerun K and the products."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from aist_selfdiag.runtime.campaign.cluster import (
    CampaignProgress,
    StopFlag,
    open_cluster,
    run_missing,
)
from aist_selfdiag.runtime.campaign.records import CampaignFolder
from aist_selfdiag.runtime.campaign.spec import (
    ESTIMATE_KEYS,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    PROG,
    code_revision,
    define,
)
from aist_selfdiag.runtime.campaign.worker import execute_run
from aist_selfdiag.runtime.config import (
    ConfigError,
)
from aist_selfdiag.runtime.orchestrator import OneLineParser

# --- products ------------------------------------------------------------------------------

def write_products(folder: CampaignFolder, figures: Path | None = None) -> str:
    """campaign.md, figures and the summary in campaign.json; the text tables."""
    from aist_selfdiag.report.campaign import METHODS, format_table, write_products

    summary = write_products(folder.doc, folder.path, figures)
    folder.doc['summary'] = summary
    folder.save()
    overall = summary['overall']
    text = [format_table(overall[m]['rows'], m, overall['runs'], overall[m]['nees'])
            for m in METHODS if m in overall]
    return '\n\n'.join(text)


# --- --rerun ---------------------------------------------------------------------------

def compare(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two records of one run (empty when identical)."""
    out = []
    if a.get('status') != b.get('status') or a.get('exit_code') != b.get('exit_code'):
        out.append(f"status {a.get('status')} (exit {a.get('exit_code')}) against "
                   f"{b.get('status')} (exit {b.get('exit_code')})")
        return out
    for key in ('dispersion', 'calibration', 'bag_digest'):
        if a.get(key) != b.get(key):
            if key == 'bag_digest' and isinstance(a.get(key), dict):
                topics = sorted(t for t in set(a[key]) | set(b.get(key) or {})
                                if a[key].get(t) != (b.get(key) or {}).get(t))
                out.append('bag differs on ' + ', '.join(topics))
            else:
                out.append(f'{key} differs')
    return out


def rerun(folder: CampaignFolder, index: int) -> int:
    """Repeat run ``index`` here, from its record, into DIR/reruns/; 0 when the drawn
    truth, the estimates and the bag are identical to the record's."""
    runs = {r['index']: r for r in folder.doc['runs']}
    if not 0 <= index < len(folder.doc['plan']):
        raise ConfigError(f'--rerun {index}: the campaign has runs 0 to '
                          f'{len(folder.doc["plan"]) - 1}')
    if index not in runs:
        raise ConfigError(f'--rerun {index}: run {index} has no record yet (--resume first)')
    old = runs[index]
    spec = folder.spec(index, folder.path / 'reruns', 0)
    spec['figures'] = True  # a run looked at again is looked at whole
    spec['stop_event'] = None
    new = execute_run(spec)
    rev = code_revision()
    print(f"run {index}, seed {old['seed']}: rerun in {new['out']} ({new['wall_s']:.1f} s)")
    if old.get('revision') != rev:
        print(f"{PROG}: note: run {index} was made by revision {old.get('revision')}, "
              f'this is {rev}', file=sys.stderr)
    diffs = compare(old, new)
    if diffs:
        print(f'{PROG}: rerun of run {index} differs: ' + '; '.join(diffs), file=sys.stderr)
        return EXIT_FAILED
    if new['status'] == 'ok':
        n = sum(len(np.asarray(np.array(c[k], dtype=object)).reshape(-1))
                for c in new['calibration'].values() for k in ESTIMATE_KEYS[:3])
        print(f"identical: the drawn truth ({len(new['dispersion'])} values), the "
              f"estimates ({n} values of {len(new['calibration'])} methods, with their σ) "
              f"and the bag ({len(new['bag_digest'])} topics)")
    else:
        print(f"identical: failed again with exit {new['exit_code']}: {new['reason']}")
    return EXIT_OK


# --- the command -------------------------------------------------------------------------

DEFINITION = ('scenario', 'seeds', 'first_seed', 'params', 'knowledge', 'sweep')


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(prog=PROG, description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default=None, help='packaged scenario or YAML file '
                    '(default quick)')
    ap.add_argument('--seeds', type=int, default=None,
                    help='seeds per swept value (default 10)')
    ap.add_argument('--first-seed', type=int, default=None, help='default 1')
    ap.add_argument('--params', default=None, help='parameters overlaid on the defaults')
    ap.add_argument('--knowledge', choices=('realistic', 'ideal'), default=None,
                    help='knowledge profile of every run (default realistic)')
    ap.add_argument('--sweep', default=None, metavar='NAME=V1,V2,...',
                    help='a parameter (or scenario.PHASE.rate_deg_s / .turns) and its values')
    ap.add_argument('--out', type=Path, default=None,
                    help='campaign folder (default runs/campaign-<UTC time>); with '
                         '--rerun, the campaign whose run is repeated')
    ap.add_argument('--resume', type=Path, default=None, metavar='DIR',
                    help='do the runs of the campaign in DIR that have no record')
    ap.add_argument('--rerun', type=int, default=None, metavar='K',
                    help='repeat run K of the campaign --out DIR and compare')
    ap.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                    help='an existing Dask cluster (default: a local cluster)')
    ap.add_argument('--jobs', type=int, default=None,
                    help='local cluster: worker processes (default: one per core)')
    ap.add_argument('--connect-timeout', type=float, default=10.0,
                    help='seconds to reach the scheduler and find a worker (default 10)')
    ap.add_argument('--worker-out', default=None, metavar='DIR',
                    help='where workers write run folders (default DIR/runs; the same path '
                         'on every worker: a shared file system, or a local folder each)')
    ap.add_argument('--no-bags', action='store_true',
                    help="delete each run's bag once its digest is recorded")
    ap.add_argument('--figures', type=Path, default=None,
                    help='write the figures here (default DIR/figures)')
    ap.add_argument('--no-progress', action='store_true', help='no progress display')
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    logging.getLogger('distributed').setLevel(logging.ERROR)
    try:
        if args.rerun is not None:
            if args.out is None:
                raise ConfigError('--rerun K needs --out DIR, the campaign folder')
            return rerun(CampaignFolder.open(args.out), args.rerun)
        if args.resume is not None:
            given = [f'--{k.replace("_", "-")}' for k in DEFINITION
                     if getattr(args, k) is not None]
            if given or args.out is not None:
                raise ConfigError(f'--resume continues the campaign as it was defined; drop '
                                  f'{(given or ["--out"])[0]}')
            folder = CampaignFolder.open(args.resume)
        else:
            for k, v in (('scenario', 'quick'), ('seeds', 10), ('first_seed', 1),
                         ('knowledge', 'realistic')):
                if getattr(args, k) is None:
                    setattr(args, k, v)
            out = args.out or Path('runs') / ('campaign-' + datetime.now(timezone.utc)
                                              .strftime('%Y%m%dT%H%M%SZ'))
            if (out / 'campaign.json').exists():
                raise ConfigError(f'{out} holds a campaign already; continue it with '
                                  f'--resume {out}')
            doc = define(args, argv)
            folder = None
        jobs = args.jobs or len(os.sched_getaffinity(0))
        if jobs < 1:
            raise ConfigError('--jobs must be at least 1')
        todo = folder.missing() if folder is not None else doc['plan']
        client = cluster = None
        if todo:
            client, cluster, description = open_cluster(args.scheduler, jobs,
                                                        args.connect_timeout)
        if folder is None:
            folder = CampaignFolder.create(out, doc)
    except ConfigError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    code = EXIT_OK
    if todo:
        out_root = Path(args.worker_out) if args.worker_out else \
            (folder.path / 'runs').resolve()
        failed_before = sum(r['status'] != 'ok' for r in folder.doc['runs'])
        progress = CampaignProgress(len(folder.doc['plan']), len(folder.doc['runs']),
                                    failed_before, not args.no_progress)
        print(f'{PROG}: {len(todo)} runs of {len(folder.doc["plan"])} on the '
              f'{description}; results in {folder.file}', file=sys.stderr)
        with StopFlag() as stop:
            try:
                info = run_missing(folder, client, description, out_root, progress, stop,
                                   args.no_bags)
            finally:
                progress.close()
                try:
                    client.close()
                    if cluster is not None:
                        cluster.close()
                except Exception:  # noqa: BLE001 - closing what may be gone
                    pass
        if info['interrupted']:
            code = 128 + (stop.signum or signal.SIGINT)
    text = write_products(folder, args.figures)
    if text:
        print(text + '\n')
    runs = folder.doc['runs']
    failed = [r for r in runs if r['status'] != 'ok']
    missing = len(folder.doc['plan']) - len(runs)
    print(f"{len(runs)} of {len(folder.doc['plan'])} runs recorded ({len(failed)} failed)"
          f"; written: {folder.file}, {folder.path / 'campaign.md'}")
    if code != EXIT_OK:
        print(f'{PROG}: interrupted with {missing} runs to do; finish with --resume '
              f'{folder.path}', file=sys.stderr)
        return code
    if failed:
        for r in failed[:5]:
            print(f"{PROG}: run {r['index']} (seed {r['seed']}) failed: {r['reason']}",
                  file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
