"""The simulated phone over a real WebSocket to the real bridge server (ROS-free core).

A scripted sink stands where the ROS node would be: it records what the bridge outputs,
acknowledges stopped episodes like the dataset writer and answers queries like the
inference node, with a policy callable (the expert, or one that stalls).
"""

from __future__ import annotations

import asyncio
import threading
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from conftest import free_port

from robopocket_ros.bridge.relay import foresight_message
from robopocket_ros.bridge.server import (
    BridgeSettings,
    PhoneBridgeServer,
    SessionInfo,
    WorldFrame,
)
from robopocket_ros.domain.actions import decode_actions
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import (
    Observation,
    TimedFrame,
    build_observation,
    decode_jpeg,
)
from robopocket_ros.domain.trajectory import ForesightMeta, ForesightPath
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.protocol import EpisodeAck
from robopocket_ros.sim import (
    SIM_STATE_SPEC,
    ExpertConfig,
    ExpertPolicy,
    InterventionRule,
    SimConfig,
    encode_sim_state,
)
from robopocket_ros.sim.phone import SimPhone, SimPhoneConfig

TOKEN = 'sim-phone-token'
FAST = ExpertConfig(speed=0.8, gripper_steps=2)
"""A brisk operator, so that real-time episodes stay short."""
Policy = Callable[[list[Observation]], np.ndarray]


class ScriptedServer:
    """The bridge's sink: records, acknowledges episodes, answers queries with ``policy``."""

    def __init__(self, policy: Policy | None = None) -> None:
        self.policy = policy
        self.server: PhoneBridgeServer | None = None
        self.frames: dict[str, list[WorldFrame]] = defaultdict(list)
        self.events: list[EpisodeEvent] = []
        self.intervenes: dict[str, int] = defaultdict(int)
        self.bases: dict[str, FloatArray] = {}
        self._armed: set[str] = set()
        self._last_query: dict[str, int] = {}
        self._queries = 0
        self._lock = threading.Lock()

    def session_started(self, info: SessionInfo) -> None:
        pass

    def add_extras(self, info: SessionInfo, names: frozenset[str]) -> None:
        pass

    def device_idle(self, device: str) -> None:
        pass

    def session_ended(self, info: SessionInfo, reason: str) -> None:
        pass

    def robot_base(self, info: SessionInfo, pose_world: FloatArray, stamp_ns: int) -> None:
        self.bases[info.device] = pose_world

    def intervene(self, info: SessionInfo, stamp_ns: int) -> None:
        with self._lock:
            self.intervenes[info.device] += 1
            self._armed.add(info.device)

    def episode_writers(self, info: SessionInfo) -> int:
        return 1                                   # this sink acknowledges every start

    def episode(self, info: SessionInfo, event: EpisodeEvent) -> None:
        with self._lock:
            self.events.append(event)
        if event.action == 'start' and self.server is not None:
            self.server.send(info.device, EpisodeAck(
                episode=event.episode, action='start', status='recording'))
        if event.action == 'stop' and self.server is not None:
            self.server.send(info.device, EpisodeAck(
                episode=event.episode, action='stop', status='saved', frames=0))

    def frame(self, info: SessionInfo, frame: WorldFrame) -> None:
        device = info.device
        with self._lock:
            self.frames[device].append(frame)
            last = self._last_query.get(device)
            due = device in self._armed or (last is not None
                                            and frame.stamp_ns - last >= 0.8e9)
            if self.policy is None or not due or device not in self.bases:
                return
            self._armed.discard(device)
            self._last_query[device] = frame.stamp_ns
            self._queries += 1
            query = self._queries
        tcp = matrix_from_pose7(frame.tcp_pose)
        timed = TimedFrame(stamp_ns=frame.stamp_ns, tcp_pose=tcp,
                           gripper_width=frame.gripper_width,
                           extras={k: np.asarray(v, np.float32) for k, v in frame.extras.items()})
        actions = self.policy([build_observation(SIM_STATE_SPEC, timed, self.bases[device])])[0]
        poses, widths = decode_actions(tcp, actions)
        path = ForesightPath(frame.stamp_ns, poses,
                             frame.stamp_ns + np.arange(1, len(poses) + 1) * 100_000_000)
        meta = ForesightMeta(query=query, stamp_ns=frame.stamp_ns, model_version='scripted-1',
                             widths=widths.tolist(), dt=0.1, exec_horizon=8,
                             server_latency_ms=1.5)
        assert self.server is not None
        self.server.send(device, foresight_message(path, meta, frame.seq))


@contextmanager
def bridge(sink: ScriptedServer) -> Iterator[PhoneBridgeServer]:
    server = PhoneBridgeServer(BridgeSettings(token=TOKEN, port=free_port()), sink)
    sink.server = server
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _phone(server: PhoneBridgeServer, device: str, **kwargs: Any) -> SimPhone:
    config = SimPhoneConfig(device=device, expert=FAST, **kwargs)
    return SimPhone(server.url, TOKEN, config)


def test_two_phones_record_demos_at_once_with_frames_true_to_the_world() -> None:
    sink = ScriptedServer()

    async def record(phone: SimPhone, seed: int) -> tuple[SimPhone, object]:
        async with phone:
            return phone, await phone.record_demo(seed)

    with bridge(sink) as server:
        phones = [_phone(server, 'pocket_a', user='ann', scene='kitchen'),
                  _phone(server, 'pocket_b', user='bob', scene='lab', image_every=3)]

        async def both() -> list[tuple[SimPhone, object]]:
            return await asyncio.gather(record(phones[0], 1), record(phones[1], 2))

        results = asyncio.run(both())
    for (phone, demo), device in zip(results, ['pocket_a', 'pocket_b'], strict=True):
        assert demo.score.points == 9 and demo.ack.status == 'saved'
        events = [(e.action, e.kind, e.user) for e in sink.events if e.device == device]
        assert events == [('start', 'demo', phone.config.user), ('stop', 'demo',
                                                                 phone.config.user)]
        assert next(e.scene for e in sink.events if e.device == device) == phone.config.scene
        frames = sink.frames[device]
        assert [f.seq for f in frames] == list(range(1, len(frames) + 1))
        # Three frames per control step; bridge TCP == simulated TCP; extras == scene state.
        assert len(frames) == 3 * (2 * phone.config.settle_steps + demo.steps)
        for frame in frames[::7]:
            state = phone.state_of(frame.seq)
            assert state is not None
            assert matrix_from_pose7(frame.tcp_pose) == pytest.approx(state.tcp, abs=1e-9)
            assert frame.gripper_width == pytest.approx(state.width)
            assert frame.extras['sim_state'] == pytest.approx(encode_sim_state(state), abs=1e-6)
        assert sink.bases[device] == pytest.approx(SimConfig().robot_base_pose(), abs=1e-12)
    with_images = [f for f in sink.frames['pocket_a'] if f.image is not None]
    assert len(with_images) == len(sink.frames['pocket_a'])
    assert decode_jpeg(with_images[0].image).shape == (480, 640, 3)
    every_third = [f.seq for f in sink.frames['pocket_b'] if f.image is not None]
    assert every_third == list(range(1, len(sink.frames['pocket_b']) + 1, 3))


def test_pi_mode_following_a_policy_that_agrees_records_no_correction() -> None:
    sink = ScriptedServer(ExpertPolicy(SIM_STATE_SPEC, config=FAST))
    with bridge(sink) as server:
        phone = _phone(server, 'pocket_pi')

        async def run() -> object:
            async with phone:
                return await phone.run_pi_episode(3)

        result = asyncio.run(run())
    assert result.score.points == 9
    assert result.corrections == () and result.unmatched_foresights == 0
    assert result.foresights >= 3 and result.model_versions == ('scripted-1',)
    assert sink.intervenes['pocket_pi'] == 1            # only the request for a first plan
    assert [e for e in sink.events if e.device == 'pocket_pi'] == []


def _stall(observations: list[Observation]) -> np.ndarray:
    out = np.zeros((len(observations), 16, 10), dtype=np.float32)
    out[:, :, 3] = 1.0
    out[:, :, 7] = 1.0
    out[:, :, 9] = 0.085
    return out


def test_pi_mode_corrects_a_stalling_policy_with_short_acknowledged_corrections() -> None:
    sink = ScriptedServer(_stall)
    rule = InterventionRule(min_correction_steps=8, max_correction_steps=16)
    with bridge(sink) as server:
        phone = _phone(server, 'pocket_fix', rule=rule, max_steps=60, image_every=0)

        async def run() -> object:
            async with phone:
                return await phone.run_pi_episode(4)

        result = asyncio.run(run())
    assert result.corrections, 'the operator never took over'
    assert all(c.ack is not None and c.ack.status == 'saved' for c in result.corrections)
    assert all(c.steps <= rule.max_correction_steps for c in result.corrections)
    assert result.expert_steps + result.policy_steps <= 60
    events = [(e.action, e.kind) for e in sink.events if e.device == 'pocket_fix']
    assert events == [('start', 'correction'), ('stop', 'correction')] * len(
        result.corrections)
    # One intervene for the first plan, one per take-over.
    assert sink.intervenes['pocket_fix'] == 1 + len(result.corrections)
    assert result.score.points > 0
