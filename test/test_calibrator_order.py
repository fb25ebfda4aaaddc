"""The calibrator's stamp order (nodes.calibrator_inputs): a sample goes only once every
earlier sample of every stream has arrived, whatever the order the topics arrive in (gyro,
then segment start, then star tracker at equal stamps). A segment that opened before an
attitude sample of the segment before it had arrived took that sample as its own first:
two runs of the same seed then differed in their diagnostics. No ROS: the queues alone,
fed the way the node feeds them."""

from __future__ import annotations

import numpy as np
import pytest

from aist_selfdiag.nodes.calibrator_inputs import GYRO, SEGMENT, STAR, StampOrderedInputs
from aist_selfdiag.runtime.config import Timing, load_params

S = 1_000_000_000
TIMING = Timing(load_params())  # the default grid: FOG 10 Hz, star tracker 5 Hz


def inputs(replay: bool, gyro_latest: int, star_latest: int,
           marker: tuple[int, int] = (0, 10**15)) -> StampOrderedInputs:
    """Queues that have received these latest stamps and this latest phase marker (its
    stamp and its segment's end)."""
    assert (TIMING.step_ns, TIMING.st_ns) == (S // 10, S // 5)
    q = StampOrderedInputs(TIMING, replay)
    q.gyro_latest, q.star_latest = gyro_latest, star_latest
    q.marker_ns, q.marker_end_ns = marker
    return q


T0 = 197_459_666_924  # a segment opening between two samples (a slew's computed start)


@pytest.mark.parametrize('replay', [False, True])
def test_segment_waits_for_the_attitude_samples_before_it(replay):
    # the gyro sample at 197.5 s has arrived, the attitude at 197.4 s not yet
    late_star = inputs(replay, gyro_latest=197_500_000_000, star_latest=197_200_000_000)
    assert not late_star.ready(T0, SEGMENT)
    # once it has (live: the last attitude before T0; replay: one at or after T0)
    arrived = 197_400_000_000 if not replay else 197_600_000_000
    assert inputs(replay, gyro_latest=197_500_000_000, star_latest=arrived).ready(T0, SEGMENT)


@pytest.mark.parametrize('replay', [False, True])
def test_segment_waits_for_the_gyro_samples_up_to_it(replay):
    early = inputs(replay, gyro_latest=197_300_000_000, star_latest=197_600_000_000)
    assert not early.ready(T0, SEGMENT)
    gyro = 197_400_000_000 if not replay else 197_500_000_000
    assert inputs(replay, gyro_latest=gyro, star_latest=197_600_000_000).ready(T0, SEGMENT)


def test_live_gyro_and_attitude_wait_for_each_other_and_the_marker():
    t = 197_400_000_000
    # a gyro sample waits for the attitude before it, and for a marker reaching its stamp
    assert not inputs(False, t, 197_000_000_000).ready(t, GYRO)
    assert inputs(False, t, 197_200_000_000).ready(t, GYRO)
    assert not inputs(False, t, 197_200_000_000, marker=(t - S // 10, t - 1)).ready(t, GYRO)
    # an attitude sample waits for the gyro sample at its stamp, and for the marker
    assert not inputs(False, t - S // 10, t).ready(t, STAR)
    assert inputs(False, t, t).ready(t, STAR)
    assert not inputs(False, t, t, marker=(t - S // 10, t)).ready(t, STAR)
    assert inputs(False, t, t, marker=(t, t)).ready(t, STAR)


# --- whole streams in shuffled arrival orders ----------------------------------------------
SEGMENTS = [(0, 'hold', 30.0), (int(30.0123e9), 'turn', 61.5), (int(61.5e9), 'hold', 90.0)]


def streams(gyro_ns: int, star_ns: int, star_offset_ns: int, end_s: float,
            markers: bool) -> dict[int, list]:
    """Each topic's messages in its own order: gyro samples every gyro_ns from gyro_ns on,
    attitudes every star_ns from star_offset_ns on and, with markers, one /maneuver/phase
    marker per control instant (0.1 s) naming the segment it lies in."""
    end = int(end_s * S)
    out = {
        GYRO: [('gyro', t) for t in range(gyro_ns, end + 1, gyro_ns)],
        STAR: [('star', t) for t in range(star_offset_ns, end + 1, star_ns)],
        SEGMENT: [],
    }
    if markers:
        for t in range(0, end + 1, S // 10):
            k = max(i for i, seg in enumerate(SEGMENTS) if seg[0] <= t + S // 10)
            t0, kind, t_end = SEGMENTS[k]
            out[SEGMENT].append(('marker', t, (0, k), t0, kind, t_end))
    return out


def arrival(per_topic: dict[int, list], rng: np.random.Generator, burst: int) -> list:
    """The topics merged in a random order that keeps each topic's own order (DDS delivers
    a topic in order, not the topics relative to one another), in runs of up to burst."""
    pos = dict.fromkeys(per_topic, 0)
    out = []
    while True:
        left = [k for k in per_topic if pos[k] < len(per_topic[k])]
        if not left:
            return out
        k = left[int(rng.integers(len(left)))]
        n = int(rng.integers(1, burst + 1))
        out.extend(per_topic[k][pos[k]:pos[k] + n])
        pos[k] += n


def taken_order(q: StampOrderedInputs, messages: list, check_runs: bool) -> list:
    """What the node hands to its estimators, in order: after each arrival every head
    that may go; at the end ('done' or 'finish') everything. With check_runs, a gyro head
    checks ready_gyro_run: exactly that many gyro samples go before anything else."""
    taken: list[tuple[int, int]] = []

    def drain() -> None:
        while (head := q.next_ready()) is not None:
            if head[1] == GYRO and check_runs:
                n = q.ready_gyro_run()
                assert n >= 1
                for _ in range(n):
                    assert q.next_ready()[1] == GYRO
                    taken.append((q.gyro.popleft()[0], GYRO))
                after = q.next_ready()
                assert after is None or after[1] != GYRO
                continue
            queue = {GYRO: q.gyro, SEGMENT: q.segments, STAR: q.star}[head[1]]
            taken.append((queue.popleft()[0], head[1]))

    for m in messages:
        if m[0] == 'gyro':
            q.add_gyro(m[1], (0.0, 0.0, 0.0))
        elif m[0] == 'star':
            q.add_star(m[1], np.array([0.0, 0.0, 0.0, 1.0]))
        else:
            q.add_marker(m[1], m[2], m[3], m[4], np.zeros(3), m[5])
        drain()
    q.drain_to(max(m[1] for m in messages))
    drain()
    assert not q.pending()
    return taken


CASES = {
    # replay: the paper bag's rates, the star tracker's 40 ms latency off the gyro grid
    'replay 10/5 Hz': dict(replay=True, gyro_ns=S // 10, star_ns=S // 5,
                           star_offset_ns=S // 5 + 40_000_000, markers=True),
    # replay: another tool's rates, some attitude stamps equal to gyro stamps
    'replay 100/2 Hz': dict(replay=True, gyro_ns=S // 100, star_ns=S // 2,
                            star_offset_ns=S // 2, markers=False),
    # live: the default grid, attitudes at the multiples of 0.2 s
    'live 10/5 Hz': dict(replay=False, gyro_ns=S // 10, star_ns=S // 5, star_offset_ns=0,
                         markers=True),
}


@pytest.mark.parametrize('case', CASES)
def test_the_order_taken_does_not_depend_on_the_arrival_order(case):
    c = dict(CASES[case])
    replay, markers = c.pop('replay'), c['markers']
    per_topic = streams(end_s=90.0, **c)
    # the expected order: every sample by stamp, gyro then segment then attitude at equal
    # stamps (a segment enters at its opening, not at its marker's stamp)
    expected = sorted([(m[1], GYRO) for m in per_topic[GYRO]]
                      + [(m[1], STAR) for m in per_topic[STAR]]
                      + [(t0, SEGMENT) for t0, _, _ in SEGMENTS if markers])
    rng = np.random.default_rng(20261224)
    for trial in range(12):
        burst = (1, 7, 60)[trial % 3]
        q = StampOrderedInputs(TIMING, replay, use_markers=markers)
        got = taken_order(q, arrival(per_topic, rng, burst), check_runs=replay)
        assert got == expected, f'{case}: trial {trial} (bursts of up to {burst})'


def test_a_marker_repeated_opens_its_segment_once():
    q = StampOrderedInputs(TIMING, replay=False)
    for t in (0, S // 10, 2 * S // 10):
        q.add_marker(t, (0, 0), 0, 'hold', np.zeros(3), 30.0)
    q.add_marker(3 * S // 10, (0, 1), 3 * S // 10, 'turn', np.zeros(3), 60.0)
    assert [s[:2] for s in q.segments] == [(0, 'hold'), (3 * S // 10, 'turn')]
    assert (q.marker_ns, q.marker_end_ns) == (3 * S // 10, 60 * S)
