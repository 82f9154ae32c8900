"""The simulated phone: the reference protocol v1 client driven by a scripted operator.

It holds a simulated world and streams what a real phone would, in real time: 30 Hz frames
(interpolated between the world's 10 Hz control steps) with the ARKit camera pose, the
gripper width, a rendered fisheye JPEG and, SIMULATION ONLY, the extras streams of its
config (``sim_state`` by default; ``perceived_state`` computed with the phone's own camera
and mount, :mod:`robopocket_ros.sim.perceived`).

- :meth:`SimPhone.record_demo`: the expert solves a layout inside a ``demo`` episode.
- :meth:`SimPhone.run_pi_episode`: PI mode. The operator follows the foresight (the TCP
  goes to the waypoint due at each control step). When a foresight disagrees with the
  expert's plan from the frame it was predicted from (:mod:`robopocket_ros.sim.intervention`)
  it presses intervene, records a short ``correction`` episode in which the expert
  controls, and hands back (stops the episode) once the policy agrees again.

Several phones (distinct devices, users and scenes) run at once with ``asyncio.gather``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from types import TracebackType

import numpy as np

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import Arm, EpisodeKind
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.geometry import (
    arkit_to_world,
    matrix_from_pose7,
    matrix_to_pose7,
    world_to_arkit,
)
from robopocket_ros.phone import PhoneClient
from robopocket_ros.protocol import EpisodeAck, Foresight, Pose7, Welcome
from robopocket_ros.sim.bimanual_scoring import BimanualScore
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.executor import MAX_STEPS, SIM_EXTRAS, SimSensors
from robopocket_ros.sim.expert import ExpertConfig, plan
from robopocket_ros.sim.extras import SIM_STATE_EXTRA
from robopocket_ros.sim.intervention import (
    Decision,
    InterventionOperator,
    InterventionRule,
    compare_plans,
)
from robopocket_ros.sim.pacing import TrainerPace
from robopocket_ros.sim.perceived import Detector
from robopocket_ros.sim.render import DEFAULT_CAMERA, CameraMount, Renderer
from robopocket_ros.sim.scoring import EpisodeScore, score_episode
from robopocket_ros.sim.world import (
    CONTROL_DT,
    FloatArray,
    SceneState,
    SimConfig,
    World,
    interpolate_scene,
)

LOG = logging.getLogger(__name__)
TASK = 'block_sorting'
FRAME_LOG = 900
"""Frames (30 s at 30 Hz) whose scene the phone remembers, to judge late foresights."""


def _pose7(matrix: FloatArray) -> Pose7:
    p = matrix_to_pose7(matrix)
    return (float(p[0]), float(p[1]), float(p[2]), float(p[3]), float(p[4]), float(p[5]),
            float(p[6]))


@dataclass(frozen=True)
class SimPhoneConfig:
    """One simulated phone and its operator."""

    device: str
    user: str = ''
    scene: str = ''
    """Scene label sent with every episode (distinct users work in distinct scenes)."""
    task: str = TASK
    rig: str = ''
    """The rig this phone is an arm of ('' for a single phone; hello ``rig``)."""
    arm: Arm = 'single'
    """Its arm in the rig (hello ``arm``)."""
    sim: SimConfig = field(default_factory=SimConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    rule: InterventionRule = field(default_factory=InterventionRule)
    fps: int = 30
    """Frames per second; a multiple of the 10 Hz control rate."""
    image_every: int = 1
    """Send an image with every n-th frame (0: never; frames then carry pose only)."""
    jpeg_quality: int = 85
    max_steps: int = MAX_STEPS
    settle_steps: int = 3
    """Still control steps before a layout's first episode starts and at the end of it."""
    timeout_s: float = 10.0
    """How long to wait for an episode acknowledgement or for the first foresight."""
    extras: tuple[str, ...] = (SIM_STATE_EXTRA,)
    """Simulated extras streams every frame carries (``executor.SIM_EXTRAS``)."""

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.fps % round(1 / CONTROL_DT):
            raise SimError(f'fps must be a positive multiple of 10, got {self.fps}')
        if self.image_every < 0 or self.settle_steps < 0 or self.timeout_s <= 0:
            raise SimError('image_every and settle_steps must be ≥ 0 and timeout_s > 0')
        if len(set(self.extras)) != len(self.extras) or not set(self.extras) <= set(SIM_EXTRAS):
            raise SimError(f'extras must be distinct names of {list(SIM_EXTRAS)}, got '
                           f'{list(self.extras)}')


@dataclass(frozen=True)
class DemoResult:
    """A recorded demonstration: its episode id, acknowledgement and score."""

    seed: int
    episode: str
    steps: int
    """Expert-controlled control steps."""
    ack: EpisodeAck
    score: EpisodeScore
    first_seq: int
    last_seq: int
    """The frames sent inside the episode (``seq`` range, inclusive)."""
    stop_sent_ns: int = 0
    """When the phone sent ``stop`` (its clock)."""


@dataclass(frozen=True)
class Correction:
    """One correction episode of a PI run."""

    episode: str
    steps: int
    ack: EpisodeAck | None
    """None if no acknowledgement came within the timeout."""


@dataclass(frozen=True)
class PIResult:
    """One PI-mode episode: the assisted score, the corrections and the foresight seen."""

    seed: int
    score: EpisodeScore | BimanualScore
    corrections: tuple[Correction, ...]
    policy_steps: int
    foresights: int
    unmatched_foresights: int
    """Foresights whose frame_seq was not a recent frame of this phone (ignored)."""
    latencies_ms: tuple[float, ...]
    model_versions: tuple[str, ...]

    @property
    def expert_steps(self) -> int:
        """Expert-controlled control steps over all corrections."""
        return sum(c.steps for c in self.corrections)


class SimPhone:
    """A simulated phone session (``async with SimPhone(...) as phone:``)."""

    def __init__(self, url: str, token: str, config: SimPhoneConfig,
                 camera: CameraModel = DEFAULT_CAMERA, mount: CameraMount | None = None,
                 robot_base: FloatArray | None = None) -> None:
        """``robot_base``: the robot base this phone announces (world; default the sim's)."""
        self.config = config
        self.robot_base = config.sim.robot_base_pose() if robot_base is None else robot_base
        self.mount = mount or CameraMount()
        self.renderer = Renderer(camera, self.mount, config.sim.geometry)
        self.detector = Detector(camera, self.mount)
        self.client = PhoneClient(url, token, config.device, camera,
                                  _pose7(self.mount.tcp_in_arkit_camera()), rig=config.rig,
                                  arm=config.arm, user=config.user)
        self.world = World.from_seed(0, config.sim)
        self.sensors = SimSensors(config.extras, 0, self.detector)
        self.trainer_pace: TrainerPace | None = None
        """Paced mode (:mod:`~robopocket_ros.sim.pacing`): set, the operator waits for the
        trainer before following the policy."""
        self._frames: OrderedDict[int, tuple[int, SceneState]] = OrderedDict()
        self._acks: dict[tuple[str, str], EpisodeAck] = {}
        self._ack_event = asyncio.Event()
        self._next_frame: float | None = None
        self._frame_count = 0
        self.client.on('episode_ack', self._on_ack)

    # ---- session -----------------------------------------------------------------------

    async def connect(self) -> Welcome:
        """Connect, then tell the server where the robot base is."""
        welcome = await self.client.connect(self.config.timeout_s)
        await self.client.send_robot_base(_pose7(world_to_arkit(self.robot_base)))
        return welcome

    async def connect_within(self, deadline_s: float, retry_s: float = 0.5) -> Welcome:
        """:meth:`connect`, tried again every ``retry_s`` while the bridge is not up yet or
        refuses; the last failure is raised after ``deadline_s``."""
        deadline = time.monotonic() + deadline_s
        while True:
            try:
                return await self.connect()
            except Exception:  # not up yet: any failure of the connection is retried
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(retry_s)

    async def close(self) -> None:
        """Close the session."""
        await self.client.close()

    async def __aenter__(self) -> SimPhone:
        await self.connect()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()

    def sent_ns(self, seq: int) -> int | None:
        """When a recent frame was sent (the phone's clock; None if unknown or too old)."""
        entry = self._frames.get(seq)
        return None if entry is None else entry[0]

    def state_of(self, seq: int) -> SceneState | None:
        """The scene at a recent frame this phone sent (None if unknown or too old)."""
        entry = self._frames.get(seq)
        return None if entry is None else entry[1]

    # ---- streaming ---------------------------------------------------------------------

    def _jpeg(self, scene: SceneState) -> bytes:
        return encode_jpeg(self.renderer.render(scene), self.config.jpeg_quality)

    async def pace(self) -> None:
        """Wait until the next frame is due at ``fps`` (after a stall, from now on)."""
        now = asyncio.get_running_loop().time()
        due = now if self._next_frame is None else self._next_frame
        if due > now:
            await asyncio.sleep(due - now)
        elif due < now - 0.5:
            LOG.warning('%s: %.2f s behind the %d Hz frame clock; catching up',
                        self.config.device, now - due, self.config.fps)
            due = now
        self._next_frame = due + 1.0 / self.config.fps

    async def _send(self, scene: SceneState) -> None:
        await self.pace()
        every = self.config.image_every
        image = None
        if every and self._frame_count % every == 0:
            image = await asyncio.to_thread(self._jpeg, scene)
        self._frame_count += 1
        frame = await self.client.send_frame(
            _pose7(self.mount.arkit_camera_pose(scene.tcp)), gripper_width=scene.width,
            image=image, features=400,
            extras={name: values.tolist() for name, values in self.sensors.read(
                scene, self._frame_count / self.config.fps).items()})
        self._frames[frame.seq] = (frame.stamp_ns, scene)
        while len(self._frames) > FRAME_LOG:
            self._frames.popitem(last=False)

    async def _advance(self, pose: FloatArray, width: float) -> SceneState:
        """One control step of the world, streamed as fps/10 interpolated frames."""
        before = self.world.state
        after = self.world.step(pose, width)
        n = round(self.config.fps * CONTROL_DT)
        for k in range(1, n + 1):
            await self._send(interpolate_scene(before, after, k / n))
        return after

    async def hold(self, steps: int = 1) -> None:
        """Stream the scene standing still for ``steps`` control steps (e.g. while the
        server's nodes discover this phone's topics)."""
        for _ in range(steps):
            await self._advance(self.world.state.tcp, self.world.state.width)

    async def _expert_step(self) -> SceneState:
        s = self.world.state
        poses, widths = plan(s, self.config.sim.geometry, self.config.expert).window(
            s.tcp, s.width, 1)
        return await self._advance(poses[0], float(widths[0]))

    # ---- episodes ----------------------------------------------------------------------

    def _on_ack(self, ack: EpisodeAck) -> None:
        self._acks[(ack.episode, ack.action)] = ack
        self._ack_event.set()

    async def _wait_ack(self, episode: str, action: str = 'stop') -> EpisodeAck | None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.timeout_s
        while (episode, action) not in self._acks:
            self._ack_event.clear()
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            try:
                async with asyncio.timeout(remaining):
                    await self._ack_event.wait()
            except TimeoutError:
                return None
        return self._acks.pop((episode, action))

    def _reset(self, seed: int) -> None:
        self.world = World.from_seed(seed, self.config.sim)
        self.sensors = SimSensors(self.config.extras, seed, self.detector)

    async def record_demo(self, seed: int, kind: EpisodeKind = 'demo') -> DemoResult:
        """The expert solves the layout of ``seed`` (for at most ``max_steps``) inside an
        episode of ``kind`` (``demo``; ``correction`` records the expert as a correction)."""
        cfg = self.config
        self._reset(seed)
        await self.hold(cfg.settle_steps)
        episode = await self.client.start_episode(kind, task=cfg.task, scene=cfg.scene,
                                                  retry_until_recording=True)
        first_seq = self.client.seq + 1
        start = self.world.state.step
        while not self.world.state.solved and self.world.state.step - start < cfg.max_steps:
            await self._expert_step()
        steps = self.world.state.step - start
        await self.hold(cfg.settle_steps)
        stop_sent_ns = self.client.now_ns()
        await self.client.stop_episode(episode, kind)
        ack = await self._wait_ack(episode)
        if ack is None:
            raise SimError(f'{cfg.device}: no acknowledgement of demo {episode} within '
                           f'{cfg.timeout_s} s: is the dataset writer running?')
        return DemoResult(seed=seed, episode=episode, steps=steps, ack=ack,
                          score=score_episode(self.world.record, self.world.state),
                          first_seq=first_seq, last_seq=self.client.seq,
                          stop_sent_ns=stop_sent_ns)

    def _foresight_poses(self, foresight: Foresight) -> tuple[FloatArray, FloatArray]:
        poses = arkit_to_world(matrix_from_pose7(np.asarray(foresight.poses, dtype=np.float64)))
        return poses, np.asarray(foresight.gripper, dtype=np.float64)

    def _waypoint(self, foresight: Foresight, frame_stamp_ns: int) -> tuple[FloatArray, float]:
        """The waypoint due at the end of the control step that starts now."""
        poses, widths = self._foresight_poses(foresight)
        dt_ns = foresight.dt * 1e9
        index = int(np.clip(round((self.client.now_ns() - frame_stamp_ns) / dt_ns), 0,
                            len(poses) - 1))
        return poses[index], float(widths[index])

    async def run_pi_episode(self, seed: int) -> PIResult:
        """Follow the foresight on the layout of ``seed``, correcting where it goes wrong."""
        cfg = self.config
        self._reset(seed)
        while not self.client.foresight.empty():
            self.client.foresight.get_nowait()
        await self.hold(cfg.settle_steps)
        await self.client.intervene()           # ask for a first plan
        operator = InterventionOperator(cfg.rule)
        following: tuple[Foresight, int] | None = None
        episode: str | None = None
        episode_steps = 0
        corrections: list[tuple[str, int]] = []
        foresights = unmatched = policy_steps = 0
        pace = self.trainer_pace
        paced_holds = 0
        """Still steps waiting for the trainer: they do not count towards ``max_steps``."""
        latencies: list[float] = []
        versions: list[str] = []
        loop = asyncio.get_running_loop()
        waiting_since = loop.time()
        while (not self.world.state.solved
               and self.world.state.step - paced_holds < cfg.max_steps):
            while not self.client.foresight.empty():
                foresight = self.client.foresight.get_nowait()
                foresights += 1
                latencies.append(foresight.server_latency_ms)
                if foresight.model_version and foresight.model_version not in versions:
                    versions.append(foresight.model_version)
                entry = self._frames.get(foresight.frame_seq)
                if entry is None:
                    unmatched += 1
                    continue
                stamp, state = entry
                policy_poses, policy_widths = self._foresight_poses(foresight)
                expert_poses, expert_widths = plan(state, cfg.sim.geometry, cfg.expert).window(
                    state.tcp, state.width, len(policy_poses))
                decision = operator.on_plan(compare_plans(
                    policy_poses[:, :3, 3], policy_widths, expert_poses[:, :3, 3],
                    expert_widths, cfg.rule, foresight.spread))
                following = (foresight, stamp)
                if decision is Decision.TAKE_OVER:
                    while pace is not None and pace.behind():   # before the take begins
                        pace.waited()
                        paced_holds += 1
                        await self.hold(1)
                    await self.client.intervene()
                    episode = await self.client.start_episode('correction', task=cfg.task,
                                                              scene=cfg.scene)
                    episode_steps = 0
            if operator.correcting and episode is not None:
                await self._expert_step()
                episode_steps += 1
                if pace is not None:
                    pace.collected(CONTROL_DT)
                if operator.on_expert_step() is Decision.HAND_BACK:
                    await self.client.stop_episode(episode, 'correction')
                    corrections.append((episode, episode_steps))
                    episode = None
            elif following is not None and pace is not None and pace.behind():
                pace.waited()
                paced_holds += 1
                await self.hold(1)
            elif following is not None:
                pose, width = self._waypoint(*following)
                await self._advance(pose, width)
                policy_steps += 1
                if pace is not None:
                    pace.collected(CONTROL_DT)
            else:
                if loop.time() - waiting_since > cfg.timeout_s:
                    raise SimError(f'{cfg.device}: no foresight within {cfg.timeout_s} s: is '
                                   'the inference node running with a model loaded?')
                await self.hold(1)
        if episode is not None:
            await self.client.stop_episode(episode, 'correction')
            corrections.append((episode, episode_steps))
        await self.hold(cfg.settle_steps)
        done = [Correction(episode=e, steps=n, ack=await self._wait_ack(e))
                for e, n in corrections]
        return PIResult(seed=seed, score=score_episode(self.world.record, self.world.state),
                        corrections=tuple(done), policy_steps=policy_steps,
                        foresights=foresights, unmatched_foresights=unmatched,
                        latencies_ms=tuple(latencies), model_versions=tuple(versions))
