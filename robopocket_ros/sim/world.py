"""The tabletop block-sorting world: R, G and B blocks, three boxes and a virtual gripper.

World frame: REP 103 (z up), the table surface at z = 0, the table centred at the origin.
The gripper is a TCP pose (z axis along the approach direction, pointing down for a
top-down grasp) and a width 0..0.085 m. Closing the gripper (width command below
:data:`GRIP_THRESHOLD`) near a block grasps it; opening it releases the held block, which
drops into the box under it or onto the table. One :meth:`World.step` is one 10 Hz control
step (``action_dt`` 0.1 s); :func:`interpolate_scene` gives the states between two steps
for 30 Hz frames. The task: put R, G, B into their boxes, in that order (docs/simulation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry import GeometryError, check_matrix, rotation_exp, rotation_log
from robopocket_ros.sim.errors import SimError
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

FloatArray = npt.NDArray[np.float64]

BLOCK_NAMES: tuple[str, ...] = ('red', 'green', 'blue')
"""Blocks (and their boxes) in the task's order: block i belongs in box i."""
N_BLOCKS = len(BLOCK_NAMES)

GRIP_THRESHOLD = 0.0625
"""A width command below this closes the gripper (midway between a held 4 cm block and open)."""
CONTROL_DT = 0.1
"""Seconds per control step: the policy's ``action_dt`` (10 Hz)."""

TOP_DOWN: FloatArray = np.diag([-1.0, 1.0, -1.0])
"""TCP rotation of a top-down grasp at yaw 0: z (approach) down, y along world y, x along
-x. It is the TCP orientation of the default robot (Rizon 4, base facing +x) at its home
pose, which keeps the wrist joint far from its limits over the whole table."""


@dataclass(frozen=True)
class Difficulty:
    """How hard a layout is: the spread of the objects and the tolerances of grasp and place."""

    spread: float = 0.45
    """Side of the square (m) that block and box centres are drawn from."""
    grasp_tolerance: float = 0.02
    """Largest horizontal offset (m) of the TCP from a block's centre that still grasps it."""
    grasp_height_tolerance: float = 0.02
    """Largest vertical offset (m) of the TCP from a block's centre that still grasps it."""
    grasp_tilt_tolerance: float = 0.35
    """Largest tilt (rad) of the approach axis from straight down that still grasps."""
    place_tolerance: float = 0.01
    """How far (m) a released block may overhang the inside of a box and still fall in."""
    start_noise: float = 0.05
    """Half-range (m) of the random offset of the gripper's start position."""

    def __post_init__(self) -> None:
        values = (self.spread, self.grasp_tolerance, self.grasp_height_tolerance,
                  self.grasp_tilt_tolerance, self.place_tolerance, self.start_noise)
        if not all(math.isfinite(v) and v >= 0 for v in values) or self.spread <= 0:
            raise SimError(f'difficulty values must be finite and non-negative: {self}')


DifficultyName = Literal['easy', 'normal', 'hard']
DIFFICULTIES: dict[DifficultyName, Difficulty] = {
    'easy': Difficulty(spread=0.35, grasp_tolerance=0.03, grasp_height_tolerance=0.03,
                       place_tolerance=0.02, start_noise=0.03),
    'normal': Difficulty(),
    'hard': Difficulty(spread=0.55, grasp_tolerance=0.012, grasp_height_tolerance=0.012,
                       grasp_tilt_tolerance=0.2, place_tolerance=0.0, start_noise=0.08),
}
"""Named presets (``normal`` is the default)."""


@dataclass(frozen=True)
class TaskGeometry:
    """Sizes (m) of the scene's objects and the gripper's reachable region."""

    block_size: float = 0.04
    box_size: float = 0.12
    """Outer side of a box."""
    box_wall: float = 0.008
    box_height: float = 0.04
    table_size: float = 1.0
    start_height: float = 0.2
    """TCP height at the start of an episode."""
    max_height: float = 0.45
    min_height: float = 0.005
    """The TCP cannot go lower than this above the table."""
    max_step: float = 0.08
    """Largest TCP translation (m) per control step; longer moves are shortened."""
    approach_radius: float = 0.05
    """A TCP this close (m) to a block counts as approaching it (1 point when scoring)."""

    def __post_init__(self) -> None:
        if self.box_size - 2 * self.box_wall <= self.block_size:
            raise SimError(f'box inside ({self.box_size - 2 * self.box_wall:.3f} m) must be '
                           f'wider than a block ({self.block_size:.3f} m)')
        if not 0 < self.min_height < self.start_height < self.max_height:
            raise SimError('need 0 < min_height < start_height < max_height')

    @property
    def box_inner_half(self) -> float:
        """Half of a box's inside width."""
        return self.box_size / 2 - self.box_wall


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated task besides the seed."""

    difficulty: Difficulty = field(default_factory=Difficulty)
    geometry: TaskGeometry = field(default_factory=TaskGeometry)
    robot_base: tuple[float, float, float] = (-0.6, 0.0, 0.0)
    """Position of the robot base in world (upright, facing +x): where IK is solved."""

    def robot_base_pose(self) -> FloatArray:
        """The robot base as a 4×4 pose in world."""
        pose = np.eye(4)
        pose[:3, 3] = self.robot_base
        return pose


def top_down_pose(position: npt.ArrayLike, yaw: float = 0.0) -> FloatArray:
    """A TCP pose at ``position`` with the approach axis straight down, turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ TOP_DOWN
    pose[:3, 3] = np.asarray(position, dtype=np.float64)
    return pose


@dataclass(frozen=True, eq=False)
class Layout:
    """Where a task starts: block and box centres on the table (x, y) and the TCP pose."""

    blocks: FloatArray      # (3, 2)
    boxes: FloatArray       # (3, 2)
    tcp: FloatArray         # (4, 4)
    seed: int = -1


def sample_layout(seed: int, config: SimConfig | None = None) -> Layout:
    """A random, non-overlapping layout from ``seed`` (the same seed gives the same layout)."""
    cfg = config or SimConfig()
    geo, diff = cfg.geometry, cfg.difficulty
    rng = np.random.default_rng(seed)
    half = diff.spread / 2
    box_gap = geo.box_size + 0.02
    block_box_gap = geo.box_size / 2 + geo.block_size / 2 + 0.02
    block_gap = 2 * geo.block_size
    for _ in range(2000):
        pts = rng.uniform(-half, half, size=(2 * N_BLOCKS, 2))
        boxes, blocks = pts[:N_BLOCKS], pts[N_BLOCKS:]
        cheb = np.abs(boxes[:, None] - boxes[None]).max(-1) + np.eye(N_BLOCKS) * 1e9
        if cheb.min() < box_gap:
            continue
        if np.abs(blocks[:, None] - boxes[None]).max(-1).min() < block_box_gap:
            continue
        dist = np.linalg.norm(blocks[:, None] - blocks[None], axis=-1) + np.eye(N_BLOCKS) * 1e9
        if dist.min() < block_gap:
            continue
        start = rng.uniform(-diff.start_noise, diff.start_noise, size=2)
        tcp = top_down_pose([start[0], start[1], geo.start_height])
        return Layout(blocks=blocks, boxes=boxes, tcp=tcp, seed=seed)
    raise SimError(f'cannot place 3 boxes and 3 blocks apart in a {diff.spread:.2f} m square: '
                   'increase Difficulty.spread or shrink TaskGeometry.box_size')


def reached_tcp(current: FloatArray, tcp_target: npt.ArrayLike, width_command: float,
                geometry: TaskGeometry) -> FloatArray:
    """Where one control step towards ``tcp_target`` takes a TCP at ``current``: moves longer
    than ``max_step`` are shortened, the TCP stays above the table and inside its square.

    Raises SimError for a target that is not a rigid pose or a non-finite width command.
    """
    target = np.asarray(tcp_target, dtype=np.float64)
    try:
        target = check_matrix(target, tol=1e-3)
    except GeometryError as exc:
        raise SimError(f'TCP target is not a rigid 4×4 pose: {exc}') from exc
    if not math.isfinite(width_command):
        raise SimError(f'gripper width command must be finite, got {width_command}')
    tcp = target.copy()
    move = tcp[:3, 3] - current[:3, 3]
    dist = float(np.linalg.norm(move))
    if dist > geometry.max_step:
        tcp[:3, 3] = current[:3, 3] + move * (geometry.max_step / dist)
    half = geometry.table_size / 2
    tcp[:3, 3] = np.clip(tcp[:3, 3], [-half, -half, geometry.min_height],
                         [half, half, geometry.max_height])
    return tcp


def approach_tilt(tcp: FloatArray) -> float:
    """Angle (rad) between a TCP's approach axis (its z) and straight down."""
    return math.acos(float(np.clip(-tcp[2, 2], -1.0, 1.0)))


@dataclass(frozen=True, eq=False)
class SceneState:
    """A snapshot of the world: what rendering, extras, the expert and scoring read.

    Compared by identity (it holds arrays).

    ``in_box[i]`` is the box block i lies in (-1: none); ``held`` the held block (-1: none).
    ``width`` is the measured gripper width (a held block stops the fingers at its size).
    """

    tcp: FloatArray                 # (4, 4) world
    width: float
    closed: bool
    blocks: FloatArray              # (3, 3) block centres, world
    boxes: FloatArray               # (3, 3) box floor centres, world (z = table)
    held: int
    in_box: npt.NDArray[np.int64]   # (3,)
    step: int = 0

    @property
    def in_own_box(self) -> npt.NDArray[np.bool_]:
        """Whether each block lies in its own box."""
        return np.asarray(self.in_box == np.arange(N_BLOCKS))

    @property
    def solved(self) -> bool:
        """Every block in its own box and nothing held."""
        return bool(self.in_own_box.all()) and self.held < 0

    @property
    def next_block(self) -> int:
        """The first block in task order that is not in its own box (3 when solved)."""
        pending = np.flatnonzero(~self.in_own_box)
        return int(pending[0]) if pending.size else N_BLOCKS


@dataclass
class EpisodeRecord:
    """What happened to each block during an episode (what scoring reads)."""

    approached: list[bool] = field(default_factory=lambda: [False] * N_BLOCKS)
    grasped: list[bool] = field(default_factory=lambda: [False] * N_BLOCKS)
    placed_step: list[int] = field(default_factory=lambda: [-1] * N_BLOCKS)
    """Step at which each block last landed in its own box (-1: never / taken out again)."""
    empty_closes: int = 0
    """Times the gripper closed on nothing."""
    first_close: tuple[float, float] | None = None
    """Horizontal and vertical offset (m) of the TCP from the block nearest it (of those on
    the table) when the gripper first closed; None: it never closed."""


class World:
    """One block-sorting episode, advanced one 10 Hz control step at a time."""

    def __init__(self, layout: Layout, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        geo = self.config.geometry
        blocks = np.zeros((N_BLOCKS, 3))
        blocks[:, :2] = layout.blocks
        blocks[:, 2] = geo.block_size / 2
        boxes = np.zeros((N_BLOCKS, 3))
        boxes[:, :2] = layout.boxes
        self.layout = layout
        self.record = EpisodeRecord()
        self._state = SceneState(
            tcp=check_matrix(layout.tcp).copy(), width=GRIPPER_STROKE_M, closed=False,
            blocks=blocks, boxes=boxes, held=-1,
            in_box=np.full(N_BLOCKS, -1, dtype=np.int64))
        self._held_offset = np.zeros(3)

    @classmethod
    def from_seed(cls, seed: int, config: SimConfig | None = None) -> World:
        """A world with the layout of ``seed``."""
        return cls(sample_layout(seed, config), config)

    @property
    def state(self) -> SceneState:
        """The current snapshot (immutable: later steps do not change it)."""
        return self._state

    def step(self, tcp_target: npt.ArrayLike, width_command: float) -> SceneState:
        """Move the TCP towards ``tcp_target`` (4×4, world) and command the gripper width."""
        geo = self.config.geometry
        s = self._state
        tcp = reached_tcp(s.tcp, tcp_target, width_command, geo)
        closed = float(width_command) < GRIP_THRESHOLD
        blocks = s.blocks.copy()
        in_box = s.in_box.copy()
        held = s.held
        if closed and not s.closed:
            held = self._grasp(tcp, blocks, in_box)
        elif not closed and s.closed and held >= 0:
            self._release(held, tcp, blocks, in_box, s.step + 1)
            held = -1
        if held >= 0:
            blocks[held] = tcp[:3, 3] + self._held_offset
        near = np.linalg.norm(blocks - tcp[:3, 3], axis=-1) <= geo.approach_radius
        for i in np.flatnonzero(near):
            self.record.approached[int(i)] = True
        width = float(np.clip(width_command, 0.0, GRIPPER_STROKE_M))
        if held >= 0:
            width = max(width, geo.block_size)
        self._state = SceneState(tcp=tcp, width=width, closed=closed, blocks=blocks,
                                 boxes=s.boxes, held=held, in_box=in_box, step=s.step + 1)
        return self._state

    def _grasp(self, tcp: FloatArray, blocks: FloatArray, in_box: npt.NDArray[np.int64]) -> int:
        diff = self.config.difficulty
        tilt = approach_tilt(tcp)
        offset = blocks - tcp[:3, 3]
        horizontal = np.linalg.norm(offset[:, :2], axis=-1)
        free = np.flatnonzero(in_box < 0)
        if self.record.first_close is None and free.size:
            nearest = int(free[np.argmin(horizontal[free])])
            self.record.first_close = (float(horizontal[nearest]),
                                       float(abs(offset[nearest, 2])))
        ok = ((horizontal <= diff.grasp_tolerance)
              & (np.abs(offset[:, 2]) <= diff.grasp_height_tolerance))
        if tilt > diff.grasp_tilt_tolerance or not ok.any():
            self.record.empty_closes += 1
            return -1
        block = int(np.flatnonzero(ok)[np.argmin(horizontal[ok])])
        self._held_offset = offset[block].copy()
        self.record.grasped[block] = True
        self.record.placed_step[block] = -1
        in_box[block] = -1
        return block

    def _release(self, block: int, tcp: FloatArray, blocks: FloatArray,
                 in_box: npt.NDArray[np.int64], step: int) -> None:
        geo, diff = self.config.geometry, self.config.difficulty
        xy = tcp[:2, 3] + self._held_offset[:2]
        rel = xy - self._state.boxes[:, :2]
        cheb = np.abs(rel).max(-1)
        inside = geo.box_inner_half - geo.block_size / 2
        box = int(np.argmin(cheb))
        if cheb[box] <= inside + diff.place_tolerance:
            xy = self._state.boxes[box, :2] + np.clip(rel[box], -inside, inside)
            in_box[block] = box
            if box == block:
                self.record.placed_step[block] = step
        elif cheb[box] < geo.box_size / 2 + geo.block_size / 2:
            # Landed on a wall: it tips off the outside of the box.
            axis = int(np.argmax(np.abs(rel[box])))
            xy = xy.copy()
            xy[axis] = self._state.boxes[box, axis] + math.copysign(
                geo.box_size / 2 + geo.block_size / 2 + 0.002, rel[box, axis])
        blocks[block] = [xy[0], xy[1], geo.block_size / 2]

    def teleport(self, tcp: npt.ArrayLike | None = None,
                 blocks: npt.ArrayLike | None = None) -> SceneState:
        """Move the TCP and/or free blocks directly (to set up perturbed test states).

        Blocks keep their box membership only if they stay inside that box; a held block
        cannot be moved this way.
        """
        s = self._state
        new_tcp = s.tcp if tcp is None else check_matrix(tcp).copy()
        new_blocks = s.blocks.copy() if blocks is None else np.asarray(blocks, float).copy()
        if new_blocks.shape != (N_BLOCKS, 3):
            raise SimError(f'blocks must be (3, 3) positions, got {new_blocks.shape}')
        in_box = s.in_box.copy()
        inside = self.config.geometry.box_inner_half - self.config.geometry.block_size / 2
        for i in range(N_BLOCKS):
            if i == s.held:
                new_blocks[i] = new_tcp[:3, 3] + self._held_offset
            elif in_box[i] >= 0 and np.abs(new_blocks[i, :2]
                                           - s.boxes[in_box[i], :2]).max() > inside:
                in_box[i] = -1
                self.record.placed_step[i] = -1
        self._state = replace(s, tcp=new_tcp, blocks=new_blocks, in_box=in_box)
        return self._state


def interpolate_pose(a: FloatArray, b: FloatArray, alpha: float) -> FloatArray:
    """The pose a fraction ``alpha`` of the way from ``a`` to ``b`` (lerp + slerp)."""
    out = np.eye(4)
    out[:3, 3] = (1 - alpha) * a[:3, 3] + alpha * b[:3, 3]
    out[:3, :3] = a[:3, :3] @ rotation_exp(alpha * rotation_log(a[:3, :3].T @ b[:3, :3]))
    return out


def interpolate_scene(a: SceneState, b: SceneState, alpha: float) -> SceneState:
    """The scene between two control steps (for 30 Hz frames: alpha = 1/3, 2/3, 1).

    Poses, block positions and the width are interpolated; discrete state (held, boxes,
    gripper closed) switches at the midpoint.
    """
    if not 0.0 <= alpha <= 1.0:
        raise SimError(f'interpolation fraction must be in [0, 1], got {alpha}')
    late = alpha >= 0.5
    src = b if late else a
    return replace(src,
                   tcp=interpolate_pose(a.tcp, b.tcp, alpha),
                   width=(1 - alpha) * a.width + alpha * b.width,
                   blocks=(1 - alpha) * a.blocks + alpha * b.blocks)
