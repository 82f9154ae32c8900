"""Clock sync: the estimator alone, then live phones with offset clocks and jittery links."""

from __future__ import annotations

import asyncio
import random
import time

import numpy as np
import pytest
from bridge_rig import Collector, phone, running_bridge
from conftest import free_port, wait_until
from geometry_msgs.msg import PoseStamped

from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.protocol import ClockError, ClockEstimator, ClockSample, marzullo

OFFSET_NS = 3_700_000_000
POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def _simulate(rng: np.random.Generator, estimator: ClockEstimator, start_ns: int,
              seconds: float, interval_s: float, drift: float = 0.0) -> int:
    """Ping/pong rounds with a +3.7 s phone clock and 10 ± 10 ms one-way delays."""
    t = float(start_ns)
    while t < start_ns + seconds * 1e9:
        def phone(server_ns: float) -> float:
            return server_ns + OFFSET_NS + drift * (server_ns - start_ns)
        down, up = rng.uniform(0, 20e6, 2)
        rx = phone(t + down)
        hold = rng.uniform(0, 1e6)
        estimator.add(ClockSample(int(t), int(rx), int(rx + hold), int(t + down + hold + up)))
        t += interval_s * 1e9
    return int(t)


def test_estimator_maps_within_1_ms_p95_after_2_s_of_jittery_sync():
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(200):
        est = ClockEstimator()
        now = _simulate(rng, est, 10**18, 2.0, 0.02)
        errors.append(abs(est.to_server_ns(now + OFFSET_NS) - now))
    assert np.percentile(errors, 95) < 1e6


def test_estimator_follows_50_ppm_drift_over_a_minute():
    rng = np.random.default_rng(3)
    est = ClockEstimator()
    start = 10**18
    now = _simulate(rng, est, start, 60.0, 0.1, drift=50e-6)
    truth_phone = now + OFFSET_NS + 50e-6 * (now - start)
    assert est.estimate is not None
    assert est.estimate.drift == pytest.approx(50e-6, abs=10e-6)
    assert abs(est.to_server_ns(int(truth_phone)) - now) < 1e6


def test_estimator_rejects_a_pong_with_negative_delay():
    est = ClockEstimator()
    with pytest.raises(ClockError, match='negative delay'):
        est.add(ClockSample(1000, 5000, 9000, 2000))


def test_estimator_refuses_mapping_before_any_sample():
    with pytest.raises(ClockError, match='no clock sample'):
        ClockEstimator().to_server_ns(5)


def test_marzullo_picks_the_region_most_intervals_agree_on():
    lows = np.array([0.0, 2.0, 3.0, 10.0])
    highs = np.array([5.0, 6.0, 4.0, 12.0])
    assert marzullo(lows, highs) == (3.0, 4.0)


def _jitter(rng: random.Random):
    return lambda: 0.010 + rng.uniform(-0.010, 0.010)


def _stream(ros_context, executor, offsets: dict[str, int]) -> dict[str, list[tuple[int, int]]]:
    """Phones with the given clock offsets and jittery links sync 2 s, then send 20 frames
    captured at the same instants; returns (true capture time, published stamp) per device."""
    col = Collector(ros_context, executor)
    got = {d: col.watch(f'/{d}/tcp_pose', PoseStamped) for d in offsets}
    port = free_port()
    truth: dict[str, list[int]] = {d: [] for d in offsets}
    with running_bridge(ros_context, executor, port):
        async def go() -> None:
            rng = random.Random(11)
            phones = [phone(port, device=d, clock_offset_ns=o, link_delay=_jitter(rng))
                      for d, o in offsets.items()]
            for p in phones:
                await p.connect()
            await asyncio.sleep(2.0)
            for _ in range(20):
                instant = time.time_ns()
                for p in phones:
                    truth[p.hello.device].append(instant)
                    await p.send_frame(POSE, stamp_ns=instant + p.clock_offset_ns)
                await asyncio.sleep(0.02)
            await asyncio.to_thread(wait_until, lambda: all(len(got[d]) == 20 for d in got),
                                    10.0, 'frames')
            for p in phones:
                await p.close()
        asyncio.run(go())
    return {d: list(zip(truth[d], [from_time_msg(m.header.stamp) for m in got[d]], strict=True))
            for d in offsets}


def test_live_phone_with_offset_clock_and_jitter_maps_within_1_ms_p95(ros_context, executor):
    pairs = _stream(ros_context, executor, {'pocket_left': OFFSET_NS})['pocket_left']
    errors = [abs(stamp - true) for true, stamp in pairs]
    assert np.percentile(errors, 95) < 1e6


def test_two_phone_rig_frames_at_one_instant_land_within_1_ms(ros_context, executor):
    got = _stream(ros_context, executor, {'pocket_left': OFFSET_NS,
                                          'pocket_right': -1_250_000_000})
    left = [stamp for _, stamp in got['pocket_left']]
    right = [stamp for _, stamp in got['pocket_right']]
    gaps = np.abs(np.array(left) - np.array(right))
    assert np.percentile(gaps, 95) < 1e6
