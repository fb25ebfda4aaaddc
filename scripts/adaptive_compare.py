#!/usr/bin/env python3
"""The adaptive calibration phase against the fixed turns, without ROS: how long each takes
to bring the least-squares calibrator's largest sigma / threshold ratio down.

--mode turns: both phases start like quick's turns phase (after a 200 s hold, with a 10 s
delay); the fixed one flies quick's six turns (60 deg about X, Y, Z out and back at 1 deg/s,
0.02 deg/s^2, 15 s dwells; turns+calibrate: also quick's three 60 deg turns about Z, 10 s
dwells). --mode calibrate: both fly the six turns and the 50 s stabilisation, then the fixed
phase flies quick's three calibration turns about Z (the worst channel). The adaptive phase
flies turns of the same rate and dwell, each chosen on board by onboard.turn_planner from
the calibrator's state, axis, sense and angle (among params.yaml
calibration.adaptive.angles_deg, or --angles; one angle: the axis and sense only), until
the largest ratio is at or below what the fixed phase ended with, or at most --max-turns
turns. The data are the kinematic synthetic turns
(plant.synthetic: datasheet FOG errors with asymmetric scale factors, star tracker with
40 ms latency and its rate noise law): the turns are flown exactly (no dynamics); the
calibrator and the planner know only the nominal parameters. For each seed it prints the
fixed phase's time and final largest ratio, the adaptive phase's time to reach that ratio
and its turns, and the decisions' CPU time; --out writes the table as Markdown.

    .venv/bin/python scripts/adaptive_compare.py --seeds 10 --mode calibrate \
        --out docs/adaptive_turns_calibrate.md
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.common.units import DEG  # noqa: E402
from aist_selfdiag.onboard.calibration import LsqCalibrator  # noqa: E402
from aist_selfdiag.onboard.nominal import (  # noqa: E402
    adaptive_thresholds,
    lsq_options,
    nominal_fog,
    nominal_star_tracker,
    planner_settings,
)
from aist_selfdiag.onboard.turn_planner import (  # noqa: E402
    CRITERIA,
    AdaptivePhase,
    TurnPlanner,
    candidate_turns,
    largest,
    sigma_ratios,
)
from aist_selfdiag.plant.fog import datasheet_defaults  # noqa: E402
from aist_selfdiag.plant.star_tracker import StarTrackerParams  # noqa: E402
from aist_selfdiag.plant.synthetic import interleave, synthetic_run  # noqa: E402
from aist_selfdiag.runtime.config import load_params  # noqa: E402

HOLD_S, DELAY_S = 200.0, 10.0
ANGLE_DEG, RATE_DEG_S, DWELL_S, ACCEL_DEG_S2 = 60.0, 1.0, 15.0, 0.02
ASYM = np.array([5e-5, -4e-5, 6e-5])  # the plant's asymmetric scale factors (params.yaml)
EVAL_NS = 1_000_000_000  # the largest ratio is read every second of data


def _fixed_plan(with_calibrate: bool) -> list[tuple]:
    plan = [(tuple(ax), s * ANGLE_DEG, RATE_DEG_S, ACCEL_DEG_S2, DWELL_S)
            for ax in np.eye(3) for s in (1.0, -1.0)]
    if with_calibrate:
        plan += [((0.0, 0.0, 1.0), s * ANGLE_DEG, RATE_DEG_S, ACCEL_DEG_S2, 10.0)
                 for s in (1.0, -1.0, 1.0)]
    return plan


class Flight:
    """One seed's data, generated turn by turn (the streams' prefixes do not depend on the
    plan's length), fed to an on-board LsqCalibrator; the largest ratio every second."""

    def __init__(self, seed: int, params: dict) -> None:
        self.seed = seed
        fog, st = nominal_fog(params), nominal_star_tracker(params)
        self.cal = LsqCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                                 fog.bias_correlation_time_s, st.sigma_cross_rad,
                                 st.sigma_about_rad, st.boresight_body, **lsq_options(params))
        self.fog_truth = dataclasses.replace(datasheet_defaults(), asymmetric_scale_factor=ASYM)
        self.st_truth = StarTrackerParams(latency_s=st.latency_s,
                                          noise_rate_scale_rad_s=st.noise_rate_scale_rad_s)
        self.thresholds = adaptive_thresholds(params)
        self.plan: list[tuple] = []
        self.fed_ns = -1
        self.history: list[tuple[float, float]] = []  # (t s, largest ratio)
        self.next_eval = 0

    def fly(self, item: tuple | None = None) -> float:
        """Appends a turn (or none: the hold alone) and feeds its data; the plan's end, s."""
        if item is not None:
            self.plan.append(item)
        run = synthetic_run(self.seed, self.fog_truth, self.st_truth, plan=self.plan,
                            hold0_s=HOLD_S + DELAY_S)
        cal = self.cal
        for ev in interleave(run):
            if ev[1] <= self.fed_ns:
                continue
            if ev[0] == 'gyro':
                cal.add_gyro(ev[1], ev[2], ev[3])
            else:
                cal.add_star_tracker(ev[1], ev[2])
            if ev[1] >= self.next_eval:
                self.next_eval = ev[1] + EVAL_NS
                r = largest(sigma_ratios(cal.estimate(), self.thresholds))[1]
                self.history.append((ev[1] * 1e-9, r))
        self.fed_ns = int(max(run['t_gyro_ns'][-1], run['t_st_ns'][-1]))
        return run['duration_s']

    def ratio(self) -> float:
        return largest(sigma_ratios(self.cal.estimate(), self.thresholds))[1]

    def first_below(self, level: float) -> float:
        """The first time (s) the largest ratio was at or below level (inf: never)."""
        return next((t for t, r in self.history if r <= level), math.inf)


def compare(seed: int, params: dict, mode: str, max_turns: int, diagonals: bool,
            angles_deg: list[float], criterion: str) -> dict:
    """One seed: the fixed phase, then the adaptive phase to the fixed phase's final ratio.

    mode 'turns': both phases start after the hold, the fixed one flies quick's six turns
    (with 'turns+calibrate' also its three about Z). mode 'calibrate': both first fly the
    six turns and quick's 50 s stabilisation; then the fixed phase flies quick's three
    calibration turns about Z (the worst channel), the adaptive one chooses turns of the same
    angle, rate and dwell (10 s)."""
    six = _fixed_plan(False)
    dwell = DWELL_S
    if mode == 'calibrate':
        last = six[-1]
        six[-1] = (*last[:4], last[4] + 50.0 + DELAY_S)  # stabilise, then the phase's delay
        calibrate = _fixed_plan(True)[6:]
        dwell = calibrate[0][4]
    fixed = Flight(seed, params)
    t_start = fixed.fly() - DELAY_S
    prefix = six if mode == 'calibrate' else []
    for item in prefix:
        t_start = fixed.fly(item) - DELAY_S
    plan = {'turns': six, 'turns+calibrate': _fixed_plan(True),
            'calibrate': calibrate if mode == 'calibrate' else []}[mode]
    for item in plan:
        t_end = fixed.fly(item)
    fixed_time = t_end - t_start
    goal = fixed.ratio()
    ada = Flight(seed, params)
    t_s = ada.fly()
    for item in prefix:
        t_s = ada.fly(item)
    planner = TurnPlanner(ada.thresholds, planner_settings(params), criterion)
    turns = candidate_turns([a * DEG for a in angles_deg], RATE_DEG_S * DEG, dwell, diagonals)
    phase = AdaptivePhase(planner, turns, max_turns, math.inf, t_start, goal=goal)
    while not phase.done:
        d = phase.next(ada.cal, t_s)
        if d.turn is not None:
            t_s = ada.fly((d.turn.axis_body, d.turn.angle_rad / DEG, RATE_DEG_S, ACCEL_DEG_S2,
                           dwell))
    names = [d.turn.name for d in phase.decisions if d.turn is not None]
    cpu = [d.cpu_s for d in phase.decisions]
    reached = ada.first_below(goal)
    if len(angles_deg) > 1:
        names = [n if '@' in n else f'{n}@{angles_deg[0]:g}' for n in names]
    return {'seed': seed, 'fixed_s': fixed_time, 'goal': goal,
            'adaptive_s': reached - t_start, 'turns': names,
            'cpu_max_s': max(cpu), 'cpu_mean_s': float(np.mean(cpu)),
            'final_ratio': ada.ratio(),
            'limit': largest(sigma_ratios(fixed.cal.estimate(), fixed.thresholds))[0]}


def bound(params: dict, depth: int, width: int, diagonals: bool) -> list[tuple[float, tuple]]:
    """The smallest largest ratio after 1..depth turns from the hold (turns mode's start), by a
    beam search of width over the planner's predictions (noise-free data, so one seed is all
    seeds): (largest ratio, turns) of the best sequence of each length. An off-line bound on
    what any order of such turns can reach, not an on-board method (width x candidates
    predictions per turn)."""
    import copy

    flight = Flight(0, params)
    flight.fly()
    planner = TurnPlanner(flight.thresholds, planner_settings(params))
    turns = candidate_turns(ANGLE_DEG * DEG, RATE_DEG_S * DEG, DWELL_S, diagonals)
    beam = [((), flight.cal)]
    best = []
    for _ in range(depth):
        grown = []
        for seq, cal in beam:
            for t in turns:
                c = copy.deepcopy(cal)
                planner.fly(c, t)
                r = sorted(sigma_ratios(c.estimate(), flight.thresholds).values(), reverse=True)
                grown.append((r, seq + (t.name,), c))
        grown.sort(key=lambda g: g[0])
        beam = [(seq, c) for _, seq, c in grown[:width]]
        best.append((grown[0][0][0], grown[0][1]))
    return best


def _axis(token: str) -> tuple[float, float, float]:
    """'+X', '-Z', '+(1,-1,1)' as a body unit axis."""
    sign = -1.0 if token[0] == '-' else 1.0
    body = token[1:]
    if body.startswith('('):
        v = np.array([float(c) for c in body[1:-1].split(',')]) / math.sqrt(3.0)
    else:
        v = np.eye(3)['XYZ'.index(body)]
    return tuple((sign * v).tolist())


def sequence(params: dict, mode: str,
             tokens: list[str]) -> tuple[float, float, float, list[str]]:
    """A given sequence of turns ('+Z@120 -Z@60 ...', axis@deg) flown as the adaptive phase
    of seed 0 (turns or calibrate mode): (the fixed phase's final largest ratio and its
    time s, the time the sequence reaches that ratio from the phase start (inf: never), each
    turn's end time and largest ratio)."""
    six = _fixed_plan(False)
    dwell = DWELL_S
    f = Flight(0, params)
    t_start = f.fly() - DELAY_S
    if mode == 'calibrate':
        last = six[-1]
        six[-1] = (*last[:4], last[4] + 50.0 + DELAY_S)
        for item in six:
            t_start = f.fly(item) - DELAY_S
        dwell = 10.0
    goal, fixed = compare_goal(params, mode)
    out = []
    for tok in tokens:
        a, ang = tok.split('@')
        t = f.fly((_axis(a), float(ang), RATE_DEG_S, ACCEL_DEG_S2, dwell))
        name, value = largest(sigma_ratios(f.cal.estimate(), f.thresholds))
        out.append(f'{tok} ends {t - t_start:.0f} s: {value:.3f} ({name})')
    return goal, fixed, f.first_below(goal) - t_start, out


def compare_goal(params: dict, mode: str) -> tuple[float, float]:
    """The fixed phase's final largest ratio and its time, s (seed 0)."""
    six = _fixed_plan(False)
    f = Flight(0, params)
    t_start = f.fly() - DELAY_S
    plan = six
    if mode == 'calibrate':
        last = six[-1]
        six[-1] = (*last[:4], last[4] + 50.0 + DELAY_S)
        for item in six:
            t_start = f.fly(item) - DELAY_S
        plan = _fixed_plan(True)[6:]
    for item in plan:
        t_end = f.fly(item)
    return f.ratio(), t_end - t_start


def bench_predict(params: dict, angles_deg: list[float], repeats: int) -> int:
    """Prints the median process CPU time of predicting every candidate (6 axes x the
    angles, 10 s dwells) from the calibrator's state at the calibrate phase's start: shared
    data (TurnPlanner.predict_all) against one TurnPlanner.predict per candidate."""
    six = _fixed_plan(False)
    last = six[-1]
    six[-1] = (*last[:4], last[4] + 50.0 + DELAY_S)
    f = Flight(0, params)
    f.fly()
    for item in six:
        f.fly(item)
    planner = TurnPlanner(f.thresholds, planner_settings(params))
    turns = candidate_turns([a * DEG for a in angles_deg], RATE_DEG_S * DEG, 10.0)
    times: dict[str, list[float]] = {'shared': [], 'separate': []}
    for _ in range(repeats):
        c0 = time.process_time()
        planner.predict_all(f.cal, turns)
        times['shared'].append(time.process_time() - c0)
        c0 = time.process_time()
        for t in turns:
            planner.predict(f.cal, t)
        times['separate'].append(time.process_time() - c0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f'{len(turns)} candidates, {repeats} repeats: shared {med["shared"]:.2f} s, '
          f'separate {med["separate"]:.2f} s (median process CPU), ratio '
          f'{med["shared"] / med["separate"]:.2f}')
    return 0


def markdown(rows: list[dict], command: str, args: argparse.Namespace,
             angles: list[float]) -> str:
    frac = [r['adaptive_s'] / r['fixed_s'] for r in rows]
    lines = [
        '# The adaptive calibration phase against the fixed turns',
        '',
        'Command:',
        '',
        f'    {command}',
        '',
        'Kinematic synthetic data (plant.synthetic: the turns flown exactly, datasheet FOG '
        'errors with asymmetric scale factors, star tracker with its latency and rate noise '
        'law); the on-board least-squares calibrator and turn planner know only the nominal '
        'parameters. Thresholds: params.yaml calibration.adaptive.*. Both phases start after '
        f'a {HOLD_S:g} s hold with a {DELAY_S:g} s delay; fixed turns {ANGLE_DEG:g} deg at '
        f'{RATE_DEG_S:g} deg/s, {ACCEL_DEG_S2:g} deg/s^2. Fixed: ' + {
            'turns': "quick's six turns (X, Y, Z out and back, 15 s dwells)",
            'turns+calibrate': "quick's six turns and its three calibration turns about Z",
            'calibrate': "after quick's six turns and its 50 s stabilisation (flown by both), "
                         "quick's three calibration turns about Z (the worst channel, 10 s "
                         "dwells)"}[args.mode]
        + '. Adaptive: turns of the same rate and dwell, '
        + (f'{angles[0]:g} deg' if len(angles) == 1 else
           'each of an angle the planner chooses among ' + ', '.join(f'{a:g}' for a in angles)
           + ' deg')
        + f' (criterion {args.criterion}); its time is from the phase start (with its 10 s '
        'delay) until its largest sigma / threshold ratio is at or below the fixed phase\'s '
        'final one (read every second).',
        '',
        '| seed | fixed phase s | fixed final largest ratio (parameter) | adaptive s to reach it '
        '| adaptive / fixed | adaptive turns (axis@deg) | decision CPU s (mean, max) |',
        '| --- | --- | --- | --- | --- | --- | --- |',
    ]
    for r, f in zip(rows, frac):
        lines.append(f"| {r['seed']} | {r['fixed_s']:.0f} | {r['goal']:.3f} ({r['limit']}) | "
                     f"{r['adaptive_s']:.0f} | {f:.0%} | {' '.join(r['turns'])} | "
                     f"{r['cpu_mean_s']:.2f}, {r['cpu_max_s']:.2f} |")
    lines += ['', f'Adaptive / fixed time over {len(rows)} seeds: mean {np.mean(frac):.0%}, '
              f'max {np.max(frac):.0%} (acceptance: at most 60 %).', '']
    return '\n'.join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--first-seed', type=int, default=0)
    ap.add_argument('--mode', choices=('turns', 'turns+calibrate', 'calibrate'),
                    default='turns',
                    help="turns: against quick's six turns; turns+calibrate: against them "
                         "and its three calibration turns; calibrate: after the six turns, "
                         "against quick's three calibration turns about Z")
    ap.add_argument('--diagonals', action='store_true',
                    help='the adaptive phase may also turn about the (+-1, +-1, +-1) axes')
    ap.add_argument('--max-turns', type=int, default=12)
    ap.add_argument('--angles', type=float, nargs='+', default=None, metavar='DEG',
                    help='the adaptive candidates\' angles, deg (default: params.yaml '
                         'calibration.adaptive.angles_deg); one angle: the old comparison')
    ap.add_argument('--criterion', choices=CRITERIA, default='per_second')

    ap.add_argument('--out', type=Path, default=None, help='write the table (Markdown)')
    ap.add_argument('--bound', type=int, default=0, metavar='N',
                    help='instead: the smallest largest ratio any sequence of 1..N turns '
                         'reaches (beam search of --width over predictions)')
    ap.add_argument('--width', type=int, default=8)
    ap.add_argument('--bench-predict', type=int, default=0, metavar='N',
                    help='instead: CPU time of one decision\'s predictions at the start of '
                         'the calibrate phase (seed 0), shared (predict_all) against one '
                         'predict per candidate, N repeats each; prints medians and ratio')
    ap.add_argument('--sequence', default=None, metavar='"AXIS@DEG ..."',
                    help="instead: fly this sequence as the adaptive phase of seed 0 (e.g. "
                         "--sequence='+Z@90 -Z@60'; --mode turns or calibrate) and print "
                         "when it reaches the fixed phase's final largest ratio")
    args = ap.parse_args()
    params = load_params(None)
    angles = args.angles or [float(a) for a in params['calibration.adaptive.angles_deg']]
    if args.bench_predict:
        return bench_predict(params, angles, args.bench_predict)
    if args.sequence:
        goal, fixed, reach, ends = sequence(params, args.mode, args.sequence.split())
        print(f'goal {goal:.3f}: reached {reach:.0f} s ({reach / fixed:.0%} of the fixed '
              f'{fixed:g} s); ' + '; '.join(ends))
        return 0
    if args.bound:
        for n, (ratio, seq) in enumerate(bound(params, args.bound, args.width,
                                               args.diagonals), start=1):
            print(f'{n} turns: largest ratio {ratio:.3f} after {" ".join(seq)}', flush=True)
        return 0
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        t0 = time.perf_counter()
        r = compare(seed, params, args.mode, args.max_turns, args.diagonals, angles,
                    args.criterion)
        rows.append(r)
        print(f"seed {seed}: fixed {r['fixed_s']:.0f} s to {r['goal']:.3f} ({r['limit']}); "
              f"adaptive {r['adaptive_s']:.0f} s ({r['adaptive_s'] / r['fixed_s']:.0%}), "
              f"turns {' '.join(r['turns'])}; decision CPU max {r['cpu_max_s']:.2f} s, "
              f"mean {r['cpu_mean_s']:.2f} s; {time.perf_counter() - t0:.0f} s wall",
              flush=True)
    if args.out is not None:
        command = '.venv/bin/python scripts/adaptive_compare.py ' + ' '.join(sys.argv[1:])
        args.out.write_text(markdown(rows, command, args, angles))
    return 0


if __name__ == '__main__':
    sys.exit(main())
