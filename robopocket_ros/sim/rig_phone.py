"""A simulated rig: two simulated phones of one rig driven by one bimanual world.

Both phones are :class:`~robopocket_ros.sim.phone.SimPhone` sessions (hello ``rig``, ``arm``
left / right, distinct devices, each announcing its own robot base) in the one world of
the table (the simulation needs no world alignment). Each 10 Hz control step is streamed as
``fps`` / 10 interpolated frames (30 Hz, as a single simulated phone), both arms' frames of
each with the same capture stamp: the TCP's camera pose, the measured width and, SIMULATION
ONLY, the ``bimanual_state`` extra; no images (the renderer draws the block-sorting scene
only). Take events go out between two frames, not together with one.

- :meth:`SimRig.record_demo`: the bimanual expert bags the bar inside a rig take the left
  phone starts and stops; both phones get the writer's acks.
- :meth:`SimRig.run_pi_episode`: PI mode. The two arms follow the rig's foresight (the
  inference node answers one rig query to both phones with the same query id); when either
  arm's plan disagrees with the bimanual expert's plan from the frame it was predicted
  from, the operator takes over, records a rig ``correction`` take in which the expert drives
  both arms, and hands back once both plans agree again (the single-arm rule and operator).
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from robopocket_ros.domain.events import EpisodeKind
from robopocket_ros.protocol import EpisodeAck, Foresight
from robopocket_ros.sim.bimanual import (
    BIMANUAL_STATE_EXTRA,
    BimanualConfig,
    BimanualState,
    BimanualWorld,
    encode_bimanual_state,
)
from robopocket_ros.sim.bimanual_executor import BIMANUAL_MAX_STEPS
from robopocket_ros.sim.bimanual_expert import plan_bimanual
from robopocket_ros.sim.bimanual_scoring import BimanualScore, score_bimanual
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.expert import ExpertConfig
from robopocket_ros.sim.intervention import (
    Decision,
    InterventionOperator,
    InterventionRule,
    PlanComparison,
    compare_plans,
)
from robopocket_ros.sim.phone import (
    FRAME_LOG,
    Correction,
    PIResult,
    SimPhone,
    SimPhoneConfig,
    _pose7,
)
from robopocket_ros.sim.world import CONTROL_DT, FloatArray, interpolate_pose

TASK = 'bimanual_bagging'


@dataclass(frozen=True)
class SimRigConfig:
    """One simulated rig, its two phones and its operator."""

    rig: str
    devices: tuple[str, str]
    """The left arm's phone, then the right arm's."""
    user: str = ''
    scene: str = ''
    task: str = TASK
    sim: BimanualConfig = field(default_factory=BimanualConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    rule: InterventionRule = field(default_factory=InterventionRule)
    max_steps: int = BIMANUAL_MAX_STEPS
    fps: int = 30
    """Frames per second of each phone; a multiple of the 10 Hz control rate."""
    settle_steps: int = 3
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if not self.rig or len(set(self.devices)) != 2:
            raise SimError(f'a rig needs a name and two different devices, got {self.rig!r} '
                           f'{self.devices}')
        self.phone(0)                                    # checks fps, steps and timeout

    def phone(self, arm: int) -> SimPhoneConfig:
        """The config of arm ``arm``'s phone (state only, no images)."""
        return SimPhoneConfig(device=self.devices[arm], user=self.user, scene=self.scene,
                              task=self.task, rig=self.rig, arm='left' if arm == 0 else 'right',
                              fps=self.fps, image_every=0, settle_steps=self.settle_steps,
                              timeout_s=self.timeout_s)


def interpolate_bimanual(a: BimanualState, b: BimanualState, alpha: float) -> BimanualState:
    """The rig between two control steps (alpha in [0, 1]): both TCPs, widths and the bar's
    ends interpolated, the discrete state (held, closed, in the bag) switching at the middle."""
    if not 0.0 <= alpha <= 1.0:
        raise SimError(f'interpolation fraction must be in [0, 1], got {alpha}')
    src = b if alpha >= 0.5 else a
    tcps = np.stack([interpolate_pose(a.tcps[i], b.tcps[i], alpha) for i in range(2)])
    widths = tuple((1 - alpha) * a.widths[i] + alpha * b.widths[i] for i in range(2))
    return replace(src, tcps=tcps, widths=(widths[0], widths[1]),
                   ends=(1 - alpha) * a.ends + alpha * b.ends)


@dataclass(frozen=True)
class RigDemoResult:
    """A rig demo: its episode id, both phones' stop acks and the score."""

    seed: int
    episode: str
    steps: int
    acks: tuple[EpisodeAck, EpisodeAck]
    """The left phone's ack of the stop, then the right phone's."""
    score: BimanualScore


@dataclass(frozen=True)
class RigPIResult(PIResult):
    """A rig PI episode (``foresights`` counts both phones'; ``latencies_ms`` the left's)."""

    paired_queries: tuple[int, ...]
    """Query ids both phones got a foresight of, in order."""
    partner_acks: int
    """Corrections whose ack also reached the right phone."""


class SimRig:
    """Both phones of a simulated rig (``connect`` / ``close``; ``phones`` for the rest)."""

    def __init__(self, url: str, token: str, config: SimRigConfig) -> None:
        self.config = config
        self.phones = tuple(SimPhone(url, token, config.phone(arm),
                                     robot_base=config.sim.robot_base_pose(arm))
                            for arm in range(2))
        self.world = BimanualWorld.from_seed(0, config.sim)
        self._frames: tuple[OrderedDict[int, tuple[int, BimanualState]], ...] = (
            OrderedDict(), OrderedDict())

    @property
    def left(self) -> SimPhone:
        """The left arm's phone (it starts and stops the rig's takes)."""
        return self.phones[0]

    async def connect(self) -> None:
        """Connect both phones (each announces its robot base)."""
        for phone in self.phones:
            await phone.connect()

    async def close(self) -> None:
        """Close both sessions."""
        await asyncio.gather(*(phone.close() for phone in self.phones))

    # ---- streaming ---------------------------------------------------------------------

    async def _send(self, state: BimanualState) -> None:
        """Both arms' frames of ``state``, captured at the same instant."""
        await self.left.pace()
        stamp = self.left.client.now_ns()
        frames = await asyncio.gather(*(phone.client.send_frame(
            _pose7(phone.mount.arkit_camera_pose(state.tcps[arm])),
            gripper_width=state.widths[arm], features=400, stamp_ns=stamp,
            extras={BIMANUAL_STATE_EXTRA: encode_bimanual_state(state, arm).tolist()})
            for arm, phone in enumerate(self.phones)))
        for log, frame in zip(self._frames, frames, strict=True):
            log[frame.seq] = (stamp, state)
            while len(log) > FRAME_LOG:
                log.popitem(last=False)

    async def _advance(self, targets: tuple[FloatArray, FloatArray],
                       widths: tuple[float, float]) -> BimanualState:
        """One control step of the world, streamed as fps/10 interpolated frames."""
        before = self.world.state
        after = self.world.step(targets[0], widths[0], targets[1], widths[1])
        n = round(self.config.fps * CONTROL_DT)
        for k in range(1, n + 1):
            await self._send(interpolate_bimanual(before, after, k / n))
        return after

    async def _between_frames(self) -> None:
        """Wait half a frame: a take event then reaches the bridge well apart from both
        arms' frames (a person's press is not timed to the camera)."""
        await asyncio.sleep(0.5 / self.config.fps)

    async def hold(self, steps: int = 1) -> None:
        """Stream both arms standing still for ``steps`` control steps."""
        for _ in range(steps):
            s = self.world.state
            await self._advance((s.tcps[0], s.tcps[1]), s.widths)

    async def _expert_step(self) -> BimanualState:
        s = self.world.state
        plans = plan_bimanual(s, self.config.sim.bar, self.config.expert)
        windows = [p.window(s.tcps[i], s.widths[i], 1) for i, p in enumerate(plans)]
        return await self._advance((windows[0][0][0], windows[1][0][0]),
                                   (float(windows[0][1][0]), float(windows[1][1][0])))

    # ---- episodes ----------------------------------------------------------------------

    def _reset(self, seed: int) -> None:
        self.world = BimanualWorld.from_seed(seed, self.config.sim)

    async def _acks(self, episode: str) -> tuple[EpisodeAck | None, EpisodeAck | None]:
        """Both phones' acks of the stop of ``episode`` (None: none within the timeout)."""
        left, right = await asyncio.gather(*(p._wait_ack(episode) for p in self.phones))
        return left, right

    async def record_demo(self, seed: int, kind: EpisodeKind = 'demo') -> RigDemoResult:
        """The expert bags the bar of ``seed``'s layout (at most ``max_steps``) in a rig take
        of ``kind`` the left phone starts and stops."""
        cfg = self.config
        self._reset(seed)
        await self.hold(cfg.settle_steps)
        await self._between_frames()
        episode = await self.left.client.start_episode(kind, task=cfg.task, scene=cfg.scene,
                                                       retry_until_recording=True)
        while not self.world.state.solved and self.world.state.step < cfg.max_steps:
            await self._expert_step()
        steps = self.world.state.step - cfg.settle_steps
        await self.hold(cfg.settle_steps)
        await self._between_frames()
        await self.left.client.stop_episode(episode, kind)
        left, right = await self._acks(episode)
        if left is None or right is None:
            raise SimError(f'rig {cfg.rig}: the stop of demo {episode} was not acknowledged '
                           f'to both phones within {cfg.timeout_s} s (left {left}, right '
                           f'{right}): is the dataset writer running?')
        return RigDemoResult(seed=seed, episode=episode, steps=steps, acks=(left, right),
                             score=score_bimanual(self.world.record, self.world.state))

    def _compare(self, state: BimanualState, foresights: tuple[Foresight, Foresight]
                 ) -> PlanComparison:
        """Both arms' plans against the expert's from ``state``: triggered if either is."""
        cfg = self.config
        plans = plan_bimanual(state, cfg.sim.bar, cfg.expert)
        arms = []
        for arm, (phone, foresight) in enumerate(zip(self.phones, foresights, strict=True)):
            poses, widths = phone._foresight_poses(foresight)
            expert_poses, expert_widths = plans[arm].window(state.tcps[arm], state.widths[arm],
                                                            len(poses))
            arms.append(compare_plans(poses[:, :3, 3], widths, expert_poses[:, :3, 3],
                                      expert_widths, cfg.rule, foresight.spread))
        spreads = [a.max_spread for a in arms if a.max_spread is not None]
        return PlanComparison(
            gripper_disagreements=max(a.gripper_disagreements for a in arms),
            max_position_error=max(a.max_position_error for a in arms),
            triggered=any(a.triggered for a in arms),
            max_spread=max(spreads) if spreads else None)

    async def run_pi_episode(self, seed: int) -> RigPIResult:
        """Follow the rig's foresight on ``seed``'s layout, correcting where it goes wrong."""
        cfg = self.config
        self._reset(seed)
        for phone in self.phones:
            while not phone.client.foresight.empty():
                phone.client.foresight.get_nowait()
        await self.hold(cfg.settle_steps)
        await self.left.client.intervene()          # ask for a first plan
        operator = InterventionOperator(cfg.rule)
        pending: dict[int, dict[int, Foresight]] = {}
        following: tuple[tuple[Foresight, Foresight], int] | None = None
        episode: str | None = None
        episode_steps = policy_steps = foresights = unmatched = 0
        corrections: list[tuple[str, int]] = []
        paired: list[int] = []
        latencies: list[float] = []
        versions: list[str] = []
        loop = asyncio.get_running_loop()
        waiting_since = loop.time()
        while not self.world.state.solved and self.world.state.step < cfg.max_steps:
            for arm, phone in enumerate(self.phones):
                while not phone.client.foresight.empty():
                    foresight = phone.client.foresight.get_nowait()
                    foresights += 1
                    if foresight.frame_seq not in self._frames[arm]:
                        unmatched += 1
                        continue
                    pending.setdefault(foresight.query, {})[arm] = foresight
            ready = sorted(q for q, got in pending.items() if len(got) == 2)
            for query in ready:
                pair = pending.pop(query)
                fl, fr = pair[0], pair[1]
                if fl.model_version != fr.model_version:
                    raise SimError(f'rig {cfg.rig}: query {query} answered with models '
                                   f'{fl.model_version} (left) and {fr.model_version} (right)')
                for old in [q for q in pending if q < query]:
                    del pending[old]            # superseded: never paired
                paired.append(query)
                latencies.append(fl.server_latency_ms)
                if fl.model_version and fl.model_version not in versions:
                    versions.append(fl.model_version)
                stamp, state = self._frames[0][fl.frame_seq]
                decision = operator.on_plan(self._compare(state, (fl, fr)))
                following = ((fl, fr), stamp)
                if decision is Decision.TAKE_OVER:
                    await self.left.client.intervene()
                    await self._between_frames()
                    episode = await self.left.client.start_episode(
                        'correction', task=cfg.task, scene=cfg.scene)
                    episode_steps = 0
            if operator.correcting and episode is not None:
                await self._expert_step()
                episode_steps += 1
                if operator.on_expert_step() is Decision.HAND_BACK:
                    await self._between_frames()
                    await self.left.client.stop_episode(episode, 'correction')
                    corrections.append((episode, episode_steps))
                    episode = None
            elif following is not None:
                (fl, fr), stamp = following
                waypoints = [phone._waypoint(f, stamp)
                             for phone, f in zip(self.phones, (fl, fr), strict=True)]
                await self._advance((waypoints[0][0], waypoints[1][0]),
                                    (waypoints[0][1], waypoints[1][1]))
                policy_steps += 1
            else:
                if loop.time() - waiting_since > cfg.timeout_s:
                    raise SimError(f'rig {cfg.rig}: no foresight for both arms within '
                                   f'{cfg.timeout_s} s: does the inference node serve the '
                                   'rig with a bimanual model?')
                await self.hold(1)
        if episode is not None:
            await self._between_frames()
            await self.left.client.stop_episode(episode, 'correction')
            corrections.append((episode, episode_steps))
        await self.hold(cfg.settle_steps)
        done = []
        partner_acks = 0
        for e, n in corrections:
            left_ack, right_ack = await self._acks(e)
            done.append(Correction(episode=e, steps=n, ack=left_ack))
            partner_acks += right_ack is not None and right_ack.status == (
                left_ack.status if left_ack is not None else None)
        return RigPIResult(seed=seed, score=score_bimanual(self.world.record, self.world.state),
                           corrections=tuple(done), policy_steps=policy_steps,
                           foresights=foresights, unmatched_foresights=unmatched,
                           latencies_ms=tuple(latencies), model_versions=tuple(versions),
                           paired_queries=tuple(paired), partner_acks=partner_acks)
