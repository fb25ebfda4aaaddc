"""The calibrator's stamp order (CalibratorNode._ready): a sample goes only once every earlier
sample of every stream has arrived, whatever the order the topics arrive in (gyro, then
segment start, then star tracker at equal stamps). A segment that opened before an
attitude sample of the segment before it had arrived took that sample as its own first:
two runs of the same seed then differed in their diagnostics."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from aist_selfdiag.nodes.calibrator import GYRO, SEGMENT, STAR, CalibratorNode
from aist_selfdiag.runtime.config import Timing, load_params

S = 1_000_000_000


def node(replay: bool, gyro_latest: int, star_latest: int,
         marker: tuple[int, int] = (0, 10**15)) -> SimpleNamespace:
    """What _ready reads of a calibrator: the live grid of the default parameters (FOG
    10 Hz, star tracker 5 Hz), the latest stamps received and the latest phase marker
    (its stamp and its segment's end)."""
    timing = Timing(load_params())
    assert (timing.step_ns, timing.st_ns) == (S // 10, S // 5)
    return SimpleNamespace(drain_ns=None, use_markers=True, replay=replay, timing=timing,
                           gyro_latest=gyro_latest, star_latest=star_latest,
                           marker_ns=marker[0], marker_end_ns=marker[1])


def ready(ns: SimpleNamespace, t: int, kind: int) -> bool:
    return CalibratorNode._ready(ns, t, kind)


T0 = 197_459_666_924  # a segment opening between two samples (a slew's computed start)


@pytest.mark.parametrize('replay', [False, True])
def test_segment_waits_for_the_attitude_samples_before_it(replay):
    # the gyro sample at 197.5 s has arrived, the attitude at 197.4 s not yet
    late_star = node(replay, gyro_latest=197_500_000_000, star_latest=197_200_000_000)
    assert not ready(late_star, T0, SEGMENT)
    # once it has (live: the last attitude before T0; replay: one at or after T0)
    arrived = 197_400_000_000 if not replay else 197_600_000_000
    assert ready(node(replay, gyro_latest=197_500_000_000, star_latest=arrived), T0, SEGMENT)


@pytest.mark.parametrize('replay', [False, True])
def test_segment_waits_for_the_gyro_samples_up_to_it(replay):
    early = node(replay, gyro_latest=197_300_000_000, star_latest=197_600_000_000)
    assert not ready(early, T0, SEGMENT)
    gyro = 197_400_000_000 if not replay else 197_500_000_000
    assert ready(node(replay, gyro_latest=gyro, star_latest=197_600_000_000), T0, SEGMENT)


def test_live_gyro_and_attitude_wait_for_each_other_and_the_marker():
    t = 197_400_000_000
    # a gyro sample waits for the attitude before it, and for a marker reaching its stamp
    assert not ready(node(False, t, 197_000_000_000), t, GYRO)
    assert ready(node(False, t, 197_200_000_000), t, GYRO)
    assert not ready(node(False, t, 197_200_000_000, marker=(t - S // 10, t - 1)), t, GYRO)
    # an attitude sample waits for the gyro sample at its stamp, and for the marker
    assert not ready(node(False, t - S // 10, t), t, STAR)
    assert ready(node(False, t, t), t, STAR)
    assert not ready(node(False, t, t, marker=(t - S // 10, t)), t, STAR)
    assert ready(node(False, t, t, marker=(t, t)), t, STAR)
