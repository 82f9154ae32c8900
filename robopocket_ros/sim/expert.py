"""The scripted expert: plans the rest of the task from any scene state.

From wherever the gripper is (mid-task, after a policy's mistakes included) it opens a
gripper that is closed on nothing, sets down a block held out of order, and then picks and
places every block not yet in its own box, in the order R, G, B. The plan is a 10 Hz
sequence of TCP poses and width commands. :class:`ExpertPolicy` wraps it as a policy that
reads only its observations (TCP pose, gripper and the ``sim_state`` extra).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.actions import ACTION_DIM, encode_actions
from robopocket_ros.domain.observation import Observation, ObservationSpec
from robopocket_ros.geometry import pose9_to_matrix, rotation_angle
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.extras import SIM_STATE_DIM, SIM_STATE_EXTRA, decode_sim_state
from robopocket_ros.sim.world import (
    CONTROL_DT,
    N_BLOCKS,
    TOP_DOWN,
    FloatArray,
    SceneState,
    TaskGeometry,
    interpolate_pose,
)
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

PRED_HORIZON = 16
"""Steps per plan a policy predicts (the policy's ``pred_horizon``, docs/design.md)."""


@dataclass(frozen=True)
class ExpertConfig:
    """How the expert moves."""

    speed: float = 0.3
    """TCP speed, m/s."""
    turn_speed: float = 1.5
    """Rotation speed, rad/s (only to straighten a tilted gripper)."""
    travel_height: float = 0.12
    """TCP height above the table while carrying."""
    release_height: float = 0.05
    """TCP height above a box floor when opening."""
    gripper_steps: int = 3
    """Control steps spent closing or opening, standing still."""
    open_width: float = GRIPPER_STROKE_M
    closed_width: float = 0.0


@dataclass(frozen=True, eq=False)
class ExpertPlan:
    """A 10 Hz plan: TCP poses (N, 4, 4) in the scene's frame and width commands (N,)."""

    poses: FloatArray
    widths: FloatArray

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def window(self, current: FloatArray, width: float,
               horizon: int = PRED_HORIZON) -> tuple[FloatArray, FloatArray]:
        """The first ``horizon`` steps; a plan that ends early holds its last step."""
        if len(self) == 0:
            return np.repeat(current[None], horizon, axis=0), np.full(horizon, width)
        idx = np.minimum(np.arange(horizon), len(self) - 1)
        return self.poses[idx], self.widths[idx]

    def actions(self, current: FloatArray, width: float,
                horizon: int = PRED_HORIZON) -> npt.NDArray[np.float32]:
        """The first ``horizon`` steps as policy actions (horizon, 10) relative to ``current``."""
        poses, widths = self.window(current, width, horizon)
        return encode_actions(current, poses, widths)


class PlanBuilder:
    """Accumulates a plan step by step from the current pose."""

    def __init__(self, tcp: FloatArray, width: float, config: ExpertConfig) -> None:
        self.pose = tcp.copy()
        self.width = width
        self.config = config
        self.poses: list[FloatArray] = []
        self.widths: list[float] = []

    def steps_to(self, position: FloatArray) -> int:
        """Control steps a :meth:`move` to ``position`` takes at the configured speeds."""
        dist = float(np.linalg.norm(position - self.pose[:3, 3]))
        angle = float(rotation_angle(self.pose[:3, :3], TOP_DOWN))
        if dist < 1e-6 and angle < 1e-6:
            return 0
        return max(1, math.ceil(dist / (self.config.speed * CONTROL_DT) - 1e-9),
                   math.ceil(angle / (self.config.turn_speed * CONTROL_DT) - 1e-9))

    def move(self, position: FloatArray, width: float, steps: int = 0) -> None:
        """Go top-down to ``position`` in a straight line, taking at least ``steps`` steps."""
        target = np.eye(4)
        target[:3, :3] = TOP_DOWN
        target[:3, 3] = position
        n = self.steps_to(position)
        if n == 0:
            return
        n = max(n, steps)
        start = self.pose
        for k in range(1, n + 1):
            pose = target if k == n else interpolate_pose(start, target, k / n)
            self.poses.append(pose)
            self.widths.append(width)
        self.pose = target
        self.width = width

    def hold(self, steps: int) -> None:
        """Stand still, keeping the width, for ``steps`` steps."""
        for _ in range(steps):
            self.poses.append(self.pose.copy())
            self.widths.append(self.width)

    def gripper(self, width: float) -> None:
        self.width = width
        self.hold(self.config.gripper_steps)

    def travel_to(self, xy: FloatArray, z: float, travel_z: float, width: float) -> None:
        """Lift (if low and not above the goal), cross at travel height, descend to ``z``."""
        here = self.pose[:3, 3]
        if np.linalg.norm(here[:2] - xy) > 0.01:
            if here[2] < travel_z - 1e-6:
                self.move(np.array([here[0], here[1], travel_z]), width)
            self.move(np.array([xy[0], xy[1], travel_z]), width)
        self.move(np.array([xy[0], xy[1], z]), width)

    def plan(self) -> ExpertPlan:
        if not self.poses:
            return ExpertPlan(poses=np.zeros((0, 4, 4)), widths=np.zeros(0))
        return ExpertPlan(poses=np.stack(self.poses), widths=np.asarray(self.widths))


def _free_spot(scene: SceneState, blocks: FloatArray, block: int,
               geometry: TaskGeometry) -> FloatArray | None:
    """The nearest table spot to the gripper that is clear of every box and other block."""
    here = scene.tcp[:2, 3]
    limit = geometry.table_size / 2 - geometry.box_size
    box_clear = geometry.box_size / 2 + geometry.block_size / 2 + 0.02
    others = np.delete(blocks[:, :2], block, axis=0)
    candidates = [here] + [here + r * np.array([math.cos(a), math.sin(a)])
                           for r in (0.06, 0.12, 0.18, 0.24, 0.3)
                           for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)]
    for xy in candidates:
        if np.abs(xy).max() > limit:
            continue
        if np.abs(scene.boxes[:, :2] - xy).max(axis=1).min() < box_clear:
            continue
        if np.linalg.norm(others - xy, axis=1).min() < 2 * geometry.block_size:
            continue
        return np.asarray(xy, dtype=np.float64)
    return None


def _drop_point(box: int, block: int, scene: SceneState, blocks: FloatArray,
                geometry: TaskGeometry) -> FloatArray:
    """Where in a box to put a block: the spot farthest from other blocks lying in it."""
    centre = scene.boxes[box, :2]
    reach = geometry.box_inner_half - geometry.block_size / 2 - 0.003
    spots = centre + np.array([[0, 0], [reach, reach], [-reach, reach], [-reach, -reach],
                               [reach, -reach]])
    inside = np.abs(blocks[:, :2] - centre).max(axis=1) < geometry.box_size / 2
    others = [blocks[i, :2] for i in range(N_BLOCKS) if i != block and inside[i]]
    if not others:
        return np.asarray(centre, dtype=np.float64)
    clearance = np.min(np.linalg.norm(spots[:, None] - np.asarray(others)[None], axis=-1), 1)
    return np.asarray(spots[int(np.argmax(clearance))], dtype=np.float64)


def plan(scene: SceneState, geometry: TaskGeometry | None = None,
         config: ExpertConfig | None = None) -> ExpertPlan:
    """The expert's plan for the rest of the task from ``scene`` (any z-up frame)."""
    geo = geometry or TaskGeometry()
    cfg = config or ExpertConfig()
    table_z = float(scene.boxes[:, 2].mean())
    travel_z = table_z + cfg.travel_height
    b = PlanBuilder(scene.tcp, scene.width, cfg)
    blocks = scene.blocks.copy()
    pending = [i for i in range(N_BLOCKS) if not scene.in_own_box[i]]

    def place(xy: FloatArray, tcp_z: float, offset: FloatArray) -> None:
        """Carry the held block (at ``offset`` from the TCP) to ``xy`` and let go."""
        b.travel_to(xy - offset[:2], tcp_z, travel_z, cfg.closed_width)
        b.gripper(cfg.open_width)
        b.move(np.array([b.pose[0, 3], b.pose[1, 3], travel_z]), cfg.open_width)

    if scene.held >= 0:
        held = scene.held
        offset = blocks[held] - scene.tcp[:3, 3]
        spot = None if held == pending[0] else _free_spot(scene, blocks, held, geo)
        if spot is None:
            place(_drop_point(held, held, scene, blocks, geo), table_z + cfg.release_height,
                  offset)
            pending.remove(held)
        else:
            place(spot, table_z + geo.block_size / 2 + 0.01 - offset[2], offset)
            blocks[held] = [spot[0], spot[1], table_z + geo.block_size / 2]
    elif scene.closed:
        b.gripper(cfg.open_width)
    for block in pending:
        target = blocks[block]
        b.travel_to(target[:2], float(target[2]), travel_z, cfg.open_width)
        b.gripper(cfg.closed_width)
        b.move(np.array([target[0], target[1], travel_z]), cfg.closed_width)
        place(_drop_point(block, block, scene, blocks, geo), table_z + cfg.release_height,
              np.zeros(3))
    return b.plan()


def scene_from_observation(spec: ObservationSpec, observation: Observation) -> SceneState:
    """The scene (in the observation's reference frame) that an observation describes.

    Needs ``spec.tcp_pose``, ``spec.gripper`` and ``sim_state`` as the only extra.
    """
    if not spec.tcp_pose or not spec.gripper or spec.extras != (SIM_STATE_EXTRA,):
        raise SimError('the expert reads observations with tcp_pose, gripper and exactly the '
                       f"extras ('{SIM_STATE_EXTRA}',); got {spec}")
    low = np.asarray(observation.low_dim, dtype=np.float64)
    if low.shape != (10 + SIM_STATE_DIM,):
        raise SimError(f'observation low_dim has {low.shape} values, expected '
                       f'{10 + SIM_STATE_DIM} (pose 9, gripper 1, sim_state {SIM_STATE_DIM})')
    tcp = pose9_to_matrix(low[:9])
    view = decode_sim_state(low[10:])
    to_frame = tcp[:3, :3].T
    blocks = view.blocks @ to_frame + tcp[:3, 3]
    boxes = view.boxes @ to_frame + tcp[:3, 3]
    in_box = np.where(view.in_own_box, np.arange(N_BLOCKS), -1).astype(np.int64)
    return SceneState(tcp=tcp, width=float(low[9]), closed=view.closed, blocks=blocks,
                      boxes=boxes, held=view.held, in_box=in_box)


class ExpertPolicy:
    """The expert as a policy: ``predict(observations) -> (B, 16, 10)`` actions.

    It sees only what a policy sees (the observation vector), so running it through the
    executor tests the executor, the extras and the action encoding end to end.
    """

    def __init__(self, spec: ObservationSpec, geometry: TaskGeometry | None = None,
                 config: ExpertConfig | None = None, horizon: int = PRED_HORIZON) -> None:
        self.spec = spec
        self.geometry = geometry or TaskGeometry()
        self.config = config or ExpertConfig()
        self.horizon = horizon

    def __call__(self, observations: Sequence[Observation]) -> npt.NDArray[np.float32]:
        out = np.zeros((len(observations), self.horizon, ACTION_DIM), dtype=np.float32)
        for i, obs in enumerate(observations):
            scene = scene_from_observation(self.spec, obs)
            out[i] = plan(scene, self.geometry, self.config).actions(
                scene.tcp, scene.width, self.horizon)
        return out
