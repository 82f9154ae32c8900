"""Closed-loop evaluation: run a policy on many simulated episodes at once and score them.

Each replanning step makes ONE ``predict`` call for all running episodes (a batch), then
executes the first ``exec_horizon`` (8) of the predicted steps (16) kinematically, as the
robot would: the TCP goes to each predicted pose in turn and the gripper takes each width.
Observations are built by the same :func:`~robopocket_ros.domain.observation.build_observation`
that training and live inference use, from the frame the simulated phone would send.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.actions import ACTION_DIM, decode_actions
from robopocket_ros.domain.observation import (
    Observation,
    ObservationSpec,
    TimedFrame,
    build_observation,
    encode_jpeg,
)
from robopocket_ros.geometry import GeometryError
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.extras import SIM_STATE_EXTRA, encode_sim_state
from robopocket_ros.sim.object_map import MAP_RELATIONS_EXTRA, OBJECT_MAP_EXTRA, ObjectMap
from robopocket_ros.sim.perceived import DEFAULT_DETECTOR, PERCEIVED_STATE_EXTRA, Detector
from robopocket_ros.sim.render import Renderer
from robopocket_ros.sim.scoring import EpisodeScore, score_episode
from robopocket_ros.sim.world import CONTROL_DT, SceneState, SimConfig, World

PredictFn = Callable[[list[Observation]], npt.ArrayLike]
"""A policy: observations of B episodes -> (B, pred_horizon, 10) actions."""

EXEC_HORIZON = 8
MAX_STEPS = 400
"""Control steps per evaluation episode (40 s; the expert needs about 120)."""
SIM_EXTRAS: tuple[str, ...] = (SIM_STATE_EXTRA, PERCEIVED_STATE_EXTRA, OBJECT_MAP_EXTRA,
                               MAP_RELATIONS_EXTRA)
"""The extras streams the simulator can produce (all SIMULATION ONLY; only ``sim_state``
is privileged)."""


class SimSensors:
    """The simulated extras ``names`` of one episode of layout ``seed``, read frame by frame
    in order: the seed keys the detector's noise, and ``object_map`` remembers what the
    detector reported in the episode's earlier frames (one instance per episode)."""

    def __init__(self, names: Iterable[str], seed: int = -1,
                 detector: Detector = DEFAULT_DETECTOR) -> None:
        self.names = tuple(names)
        unknown = [n for n in self.names if n not in SIM_EXTRAS]
        if unknown:
            raise SimError(f'the simulator has no extras stream {unknown[0]!r}; it provides '
                           f'{list(SIM_EXTRAS)}')
        self.seed = seed
        self.detector = detector
        self.object_map = ObjectMap()

    def note(self, scene: SceneState, stamp_s: float | None = None) -> None:
        """A frame the policy is not asked about (between two queries): only the memory
        takes it in."""
        if self._remembers:
            self.read(scene, stamp_s)

    @property
    def _remembers(self) -> bool:
        return OBJECT_MAP_EXTRA in self.names or MAP_RELATIONS_EXTRA in self.names

    def read(self, scene: SceneState, stamp_s: float | None = None
             ) -> dict[str, npt.NDArray[np.float32]]:
        """The extras of the frame of ``scene`` at ``stamp_s`` in the episode (default: its
        control step's time)."""
        out: dict[str, npt.NDArray[np.float32]] = {}
        detection = np.zeros(0, np.float32)
        if PERCEIVED_STATE_EXTRA in self.names or self._remembers:
            detection = self.detector.encode(scene, self.seed)
        if self._remembers:
            remembered = self.object_map.update(
                detection, scene.tcp, scene.step * CONTROL_DT if stamp_s is None else stamp_s)
        for name in self.names:
            if name == SIM_STATE_EXTRA:
                out[name] = encode_sim_state(scene)
            elif name == PERCEIVED_STATE_EXTRA:
                out[name] = detection
            elif name == OBJECT_MAP_EXTRA:
                out[name] = remembered
            else:
                out[name] = self.object_map.relations(scene.tcp)
        return out


def sim_extras(scene: SceneState, names: Iterable[str], seed: int = -1,
               detector: Detector = DEFAULT_DETECTOR) -> dict[str, npt.NDArray[np.float32]]:
    """The simulated extras ``names`` of the single frame ``scene`` (``object_map`` then
    knows this frame only; an episode reads a :class:`SimSensors`); raises SimError for a
    name not in :data:`SIM_EXTRAS`."""
    return SimSensors(names, seed, detector).read(scene)


def sim_frame(scene: SceneState, renderer: Renderer | None = None, seq: int = -1,
              jpeg_quality: int = 85, *, extras: Iterable[str] = (SIM_STATE_EXTRA,),
              seed: int = -1, sensors: SimSensors | None = None) -> TimedFrame:
    """The frame a simulated phone sends for ``scene`` in the episode of layout ``seed``
    (image only with a renderer; the extras named, see :func:`sim_extras`, or those of the
    episode's ``sensors``)."""
    jpeg = None if renderer is None else encode_jpeg(renderer.render(scene), jpeg_quality)
    values = (sensors or SimSensors(extras, seed)).read(scene)
    return TimedFrame(stamp_ns=round(scene.step * CONTROL_DT * 1e9), tcp_pose=scene.tcp,
                      gripper_width=scene.width, jpeg=jpeg, extras=values, seq=seq)


def spec_sensors(spec: ObservationSpec, seed: int = -1) -> SimSensors:
    """The sensors of one episode for a policy of ``spec``: the simulated extras it names
    (an extra the simulator lacks then fails in ``build_observation``)."""
    return SimSensors([name for name in spec.extras if name in SIM_EXTRAS], seed)


def observe(scene: SceneState, spec: ObservationSpec, reference: npt.NDArray[np.float64],
            renderer: Renderer | None = None, seed: int = -1,
            sensors: SimSensors | None = None) -> Observation:
    """The policy observation of ``scene`` in the episode of layout ``seed`` (rendered only
    if the spec takes an image); ``sensors`` (:func:`spec_sensors`) carry the episode's
    memory from frame to frame, without them this frame is the episode's only one."""
    frame = sim_frame(scene, renderer if spec.image_size is not None else None,
                      sensors=sensors or spec_sensors(spec, seed))
    return build_observation(spec, frame, reference)


class TaskScore(Protocol):
    """What every task's episode score gives (block sorting's, the bimanual task's)."""

    @property
    def points(self) -> int: ...

    @property
    def normalized(self) -> float: ...

    @property
    def success(self) -> bool: ...


S = TypeVar('S', bound=TaskScore)


@dataclass(frozen=True)
class EvalResult(Generic[S]):
    """Scores of an evaluation, one per seed, and how many batched queries it took."""

    seeds: tuple[int, ...]
    scores: tuple[S, ...]
    queries: int

    @property
    def mean_score(self) -> float:
        """Mean normalised score (points / the task's maximum)."""
        return float(np.mean([s.normalized for s in self.scores])) if self.scores else 0.0

    @property
    def success_rate(self) -> float:
        """Fraction of episodes with every point."""
        return float(np.mean([s.success for s in self.scores])) if self.scores else 0.0


def check_actions(actions: npt.ArrayLike, batch: int, exec_horizon: int,
                  action_dim: int = ACTION_DIM) -> npt.NDArray[np.float64]:
    """``predict``'s output as float64 (B, H, ``action_dim``), checked for shape and
    finiteness."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != batch or a.shape[1] < exec_horizon or a.shape[2] != action_dim:
        raise SimError(f'predict returned actions of shape {a.shape}; expected ({batch}, '
                       f'>= {exec_horizon}, {action_dim}) for {batch} observations')
    if not np.all(np.isfinite(a)):
        raise SimError('predict returned non-finite actions')
    return a


def evaluate(predict: PredictFn, spec: ObservationSpec, seeds: Sequence[int],
             config: SimConfig | None = None, *, exec_horizon: int = EXEC_HORIZON,
             max_steps: int = MAX_STEPS, renderer: Renderer | None = None
             ) -> EvalResult[EpisodeScore]:
    """Run ``predict`` closed-loop on the layouts of ``seeds`` and score every episode.

    An episode ends when every block is in its own box or after ``max_steps`` steps.
    """
    if exec_horizon < 1 or max_steps < 1:
        raise SimError('exec_horizon and max_steps must be at least 1')
    cfg = config or SimConfig()
    if spec.image_size is not None and renderer is None:
        renderer = Renderer(geometry=cfg.geometry)
    reference = cfg.robot_base_pose()
    worlds = [World.from_seed(int(s), cfg) for s in seeds]
    sensors = [spec_sensors(spec, int(s)) for s in seeds]
    running = list(range(len(worlds)))
    queries = 0
    while running:
        observations = [observe(worlds[i].state, spec, reference, renderer,
                                sensors=sensors[i]) for i in running]
        actions = check_actions(predict(observations), len(running), exec_horizon)
        queries += 1
        for j, i in enumerate(running):
            world = worlds[i]
            try:
                poses, widths = decode_actions(world.state.tcp, actions[j, :exec_horizon])
            except GeometryError as exc:
                raise SimError(f'episode {i} (seed {seeds[i]}): undecodable actions: {exc}'
                               ) from exc
            for pose, width in zip(poses, widths, strict=True):
                if world.state.solved or world.state.step >= max_steps:
                    break
                sensors[i].note(world.step(pose, float(width)))
        running = [i for i in running
                   if not worlds[i].state.solved and worlds[i].state.step < max_steps]
    scores = tuple(score_episode(w.record, w.state) for w in worlds)
    return EvalResult(seeds=tuple(int(s) for s in seeds), scores=scores, queries=queries)
