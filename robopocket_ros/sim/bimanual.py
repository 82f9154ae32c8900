"""The two-arm bagging world: a long bar that only both grippers together can lift, and a bag.

World frame as in :mod:`robopocket_ros.sim.world` (the table, z up). Two grippers, ``left``
(arm 0) and ``right`` (arm 1), each a TCP pose and a width like the single-arm one, both in
this one frame. The bar (0.30 m long, 4 cm square) lies across the table with its left end
towards +y; each arm grasps its own end (arm i the grasp point i, 3 cm in from that end).
It stays in the grippers only while it stays level and rigid: when the two grasp points
differ in height by more than ``level_tolerance`` (3 cm) or their horizontal distance
changes by more than ``slip_tolerance``, it slips out of both grippers and falls: a drop.
A bar held at one end only keeps its other end where it rests, so lifting it with one arm
drops it. The task: lift it with both arms and put it into the bag (docs/simulation.md,
*Bimanual task*).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry import check_matrix
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.world import (
    GRIP_THRESHOLD,
    Difficulty,
    FloatArray,
    TaskGeometry,
    approach_tilt,
    reached_tcp,
    top_down_pose,
)
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

ARM_NAMES: tuple[str, str] = ('left', 'right')
"""Arm i grasps the bar's end i (the left end lies towards +y)."""
BIMANUAL_STATE_EXTRA = 'bimanual_state'
"""Extras name of the per-arm scene state the simulated arms send (simulation only)."""
BIMANUAL_STATE_LABELS: tuple[str, ...] = (
    'own_end.x', 'own_end.y', 'own_end.z', 'other_end.x', 'other_end.y', 'other_end.z',
    'bag.x', 'bag.y', 'bag.z', 'held_by_self', 'held_by_other', 'closed')
"""Meaning of each :func:`encode_bimanual_state` value: positions in the arm's TCP frame."""
BIMANUAL_STATE_DIM = len(BIMANUAL_STATE_LABELS)


@dataclass(frozen=True)
class BarGeometry:
    """Sizes (m) of the bar and the bag, the start and the slip rule."""

    bar_length: float = 0.30
    bar_size: float = 0.04
    """Side of the bar's square cross-section."""
    grasp_inset: float = 0.03
    """Distance of each grasp point from its end of the bar."""
    bag_length: float = 0.40
    """Outer size of the bag along y (the bar's direction when it is put in)."""
    bag_width: float = 0.16
    """Outer size of the bag along x."""
    bag_wall: float = 0.008
    bag_height: float = 0.06
    level_tolerance: float = 0.03
    """Largest height difference of the two grasp points before the bar slips out."""
    slip_tolerance: float = 0.02
    """Largest change of the grasp points' horizontal distance before the bar slips out."""
    lift_height: float = 0.05
    """The bar counts as lifted when its underside is this high above the table."""
    arm_spacing: float = 0.5
    """Distance (m) between the two robot bases, along y."""

    def __post_init__(self) -> None:
        if self.bar_length - 2 * self.grasp_inset <= 0:
            raise SimError('the grasp points must lie inside the bar')
        if (self.bag_length - 2 * self.bag_wall <= self.bar_length
                or self.bag_width - 2 * self.bag_wall <= self.bar_size):
            raise SimError(f'the bag inside must be larger than the bar: {self}')

    @property
    def grasp_half(self) -> float:
        """Distance of each grasp point from the bar's centre."""
        return self.bar_length / 2 - self.grasp_inset

    @property
    def bag_inner_half(self) -> FloatArray:
        """Half of the bag's inside (x, y)."""
        return np.array([self.bag_width / 2 - self.bag_wall, self.bag_length / 2 - self.bag_wall])


@dataclass(frozen=True)
class BimanualConfig:
    """Everything that defines the bimanual task besides the seed."""

    difficulty: Difficulty = field(default_factory=Difficulty)
    """Grasp tolerances, place tolerance and start noise (``spread`` is not used)."""
    geometry: TaskGeometry = field(default_factory=TaskGeometry)
    """The TCP's reach and step limits (the block and box sizes are not used)."""
    bar: BarGeometry = field(default_factory=BarGeometry)
    base_x: float = -0.6
    """Both robot bases stand at this x, facing +x, ``arm_spacing`` apart."""

    def robot_base_pose(self, arm: int) -> FloatArray:
        """Arm ``arm``'s robot base (upright, facing +x) as a 4×4 pose in world."""
        pose = np.eye(4)
        pose[:3, 3] = [self.base_x, (0.5 - arm) * self.bar.arm_spacing, 0.0]
        return pose


@dataclass(frozen=True, eq=False)
class BimanualLayout:
    """Where the task starts: the bar's centre (x, y) and yaw, the bag's centre, both TCPs."""

    bar: FloatArray        # (2,)
    bar_yaw: float
    bag: FloatArray        # (2,)
    tcps: FloatArray       # (2, 4, 4)
    seed: int = -1


def bar_ends(centre: npt.ArrayLike, yaw: float, bar: BarGeometry) -> FloatArray:
    """The two grasp points (2, 3) of a level bar: end 0 at +``grasp_half`` along its axis,
    the axis at ``yaw`` from +y."""
    c = np.asarray(centre, dtype=np.float64)
    axis = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    return np.stack([c + bar.grasp_half * axis, c - bar.grasp_half * axis])


def sample_bimanual_layout(seed: int, config: BimanualConfig | None = None) -> BimanualLayout:
    """A random layout from ``seed``: the bar and the bag apart, each TCP above its side."""
    cfg = config or BimanualConfig()
    bar, diff = cfg.bar, cfg.difficulty
    rng = np.random.default_rng(seed)
    bag_half = np.array([bar.bag_width, bar.bag_length]) / 2
    for _ in range(2000):
        centre = rng.uniform([-0.2, -0.1], [0.05, 0.1])
        yaw = float(rng.uniform(-0.35, 0.35))
        bag = rng.uniform([-0.05, -0.1], [0.25, 0.1])
        along = np.linspace(-bar.bar_length / 2, bar.bar_length / 2, 7)
        points = centre + along[:, None] * np.array([-math.sin(yaw), math.cos(yaw)])
        if (np.abs(points - bag) <= bag_half + bar.bar_size / 2 + 0.03).all(axis=1).any():
            continue
        starts = centre + np.array([[0.0, 0.15], [0.0, -0.15]]) + rng.uniform(
            -diff.start_noise, diff.start_noise, size=(2, 2))
        tcps = np.stack([top_down_pose([x, y, cfg.geometry.start_height]) for x, y in starts])
        return BimanualLayout(bar=centre, bar_yaw=yaw, bag=bag, tcps=tcps, seed=seed)
    raise SimError('cannot place the bar and the bag apart on the table')


@dataclass(frozen=True, eq=False)
class BimanualState:
    """A snapshot of the bimanual world (compared by identity: it holds arrays).

    Index 0 is the left arm (and the bar's left end), 1 the right. ``ends`` are the bar's
    grasp points in world; ``held[i]``: arm i holds end i; ``widths`` the measured widths.
    """

    tcps: FloatArray                # (2, 4, 4)
    widths: tuple[float, float]
    closed: tuple[bool, bool]
    held: tuple[bool, bool]
    ends: FloatArray                # (2, 3)
    bag: FloatArray                 # (3,) bag floor centre
    in_bag: bool
    """The bar rests inside the bag (never while held)."""
    step: int = 0

    @property
    def bar_centre(self) -> FloatArray:
        """The bar's centre in world."""
        return np.asarray(self.ends.mean(axis=0))

    @property
    def bar_pose(self) -> FloatArray:
        """The bar's pose (4×4, world): origin its centre, y along it towards the left end."""
        y = self.ends[0] - self.ends[1]
        y = y / np.linalg.norm(y)
        x = np.cross(y, [0.0, 0.0, 1.0])
        x = x / np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, y, np.cross(x, y)], axis=1)
        pose[:3, 3] = self.bar_centre
        return pose

    @property
    def solved(self) -> bool:
        """The bar rests in the bag and neither arm holds it."""
        return self.in_bag and not any(self.held)


@dataclass
class BimanualRecord:
    """What happened during an episode (what scoring reads)."""

    grasped_both: bool = False
    """Both arms held the bar at once at some step."""
    lifted: bool = False
    """Held by both, its underside was at least ``lift_height`` above the table."""
    drops: int = 0
    """Times the bar slipped out of the grippers."""
    empty_closes: int = 0
    """Times a gripper closed without grasping its end."""


class BimanualWorld:
    """One bagging episode, advanced one 10 Hz control step at a time for both arms."""

    def __init__(self, layout: BimanualLayout, config: BimanualConfig | None = None) -> None:
        self.config = config or BimanualConfig()
        bar = self.config.bar
        tcps = np.stack([check_matrix(t).copy() for t in layout.tcps])
        if tcps.shape != (2, 4, 4):
            raise SimError(f'a bimanual layout needs two TCP poses, got {tcps.shape}')
        self.layout = layout
        self.record = BimanualRecord()
        ends = bar_ends([*layout.bar, bar.bar_size / 2], layout.bar_yaw, bar)
        self._state = BimanualState(
            tcps=tcps, widths=(GRIPPER_STROKE_M, GRIPPER_STROKE_M), closed=(False, False),
            held=(False, False), ends=ends, bag=np.array([*layout.bag, 0.0]), in_bag=False)
        self._offsets = np.zeros((2, 3))

    @classmethod
    def from_seed(cls, seed: int, config: BimanualConfig | None = None) -> BimanualWorld:
        """A world with the layout of ``seed``."""
        return cls(sample_bimanual_layout(seed, config), config)

    @property
    def state(self) -> BimanualState:
        """The current snapshot (immutable: later steps do not change it)."""
        return self._state

    def step(self, left_target: npt.ArrayLike, left_width: float,
             right_target: npt.ArrayLike, right_width: float) -> BimanualState:
        """Move both TCPs towards their targets (4×4, world) and command both widths."""
        s = self._state
        geo, bar = self.config.geometry, self.config.bar
        tcps = np.stack([reached_tcp(s.tcps[i], t, w, geo) for i, (t, w) in
                         enumerate(((left_target, left_width), (right_target, right_width)))])
        commands = (float(left_width), float(right_width))
        closed = (commands[0] < GRIP_THRESHOLD, commands[1] < GRIP_THRESHOLD)
        held = [s.held[i] and closed[i] for i in range(2)]
        ends = s.ends.copy()
        in_bag = s.in_bag
        for i in range(2):
            if held[i]:
                ends[i] = tcps[i, :3, 3] + self._offsets[i]
        if any(held):
            for i in range(2):
                if not held[i] and s.held[i]:   # released: this end falls onto its support
                    ends[i, 2] = self._support(ends[i, :2]) + bar.bar_size / 2
            if not self._intact(ends):
                self.record.drops += 1
                held = [False, False]
        if not any(held) and any(s.held):
            ends, in_bag = self._land(ends)
        for i in range(2):
            if closed[i] and not s.closed[i]:
                held[i] = self._grasp(i, tcps[i], ends)
                in_bag = in_bag and not held[i]
        if all(held):
            self.record.grasped_both = True
            if float(ends[:, 2].min()) - bar.bar_size / 2 >= bar.lift_height:
                self.record.lifted = True
        widths = tuple(max(float(np.clip(commands[i], 0.0, GRIPPER_STROKE_M)),
                           bar.bar_size if held[i] else 0.0) for i in range(2))
        self._state = BimanualState(tcps=tcps, widths=(widths[0], widths[1]), closed=closed,
                                    held=(held[0], held[1]), ends=ends, bag=s.bag,
                                    in_bag=in_bag, step=s.step + 1)
        return self._state

    def _grasp(self, arm: int, tcp: FloatArray, ends: FloatArray) -> bool:
        diff = self.config.difficulty
        offset = ends[arm] - tcp[:3, 3]
        if (approach_tilt(tcp) > diff.grasp_tilt_tolerance
                or float(np.linalg.norm(offset[:2])) > diff.grasp_tolerance
                or abs(float(offset[2])) > diff.grasp_height_tolerance):
            self.record.empty_closes += 1
            return False
        self._offsets[arm] = offset
        return True

    def _intact(self, ends: FloatArray) -> bool:
        """Whether grasp points this far apart are still the rigid, level bar."""
        bar = self.config.bar
        span = float(np.linalg.norm(ends[0, :2] - ends[1, :2]))
        return (abs(float(ends[0, 2] - ends[1, 2])) <= bar.level_tolerance
                and abs(span - 2 * bar.grasp_half) <= bar.slip_tolerance)

    def _support(self, xy: FloatArray) -> float:
        """Height of what lies under ``xy``: the bag's rim over its walls, else the table."""
        bar = self.config.bar
        rel = np.abs(xy - self._state.bag[:2])
        on_wall = (rel <= [bar.bag_width / 2, bar.bag_length / 2]).all() and not (
            rel < bar.bag_inner_half).all()
        return float(self._state.bag[2]) + (bar.bag_height if on_wall else 0.0)

    def _land(self, ends: FloatArray) -> tuple[FloatArray, bool]:
        """Where a released bar comes to rest (level, its axis kept): its ends and whether it
        lies in the bag. A bar overhanging the bag's inside (more than ``place_tolerance``)
        rests on the rim or the table."""
        bar, diff = self.config.bar, self.config.difficulty
        centre = ends.mean(axis=0)
        axis = ends[0, :2] - ends[1, :2]
        yaw = math.atan2(-axis[0], axis[1])
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        footprint = np.array([bar.bar_length * s + bar.bar_size * c,
                              bar.bar_length * c + bar.bar_size * s]) / 2
        room = bar.bag_inner_half - footprint
        rel = centre[:2] - self._state.bag[:2]
        if (np.abs(rel) <= room + diff.place_tolerance).all():
            xy = self._state.bag[:2] + np.clip(rel, -np.maximum(room, 0), np.maximum(room, 0))
            return bar_ends([*xy, self._state.bag[2] + bar.bar_size / 2], yaw, bar), True
        tips = bar_ends([*centre[:2], 0.0], yaw, bar)[:, :2]
        tips = centre[:2] + (tips - centre[:2]) * (bar.bar_length / 2 / bar.grasp_half)
        z = max(self._support(p) for p in (*tips, centre[:2]))
        return bar_ends([*centre[:2], z + bar.bar_size / 2], yaw, bar), False


def encode_bimanual_state(state: BimanualState, arm: int) -> npt.NDArray[np.float32]:
    """Arm ``arm``'s view of the scene (:data:`BIMANUAL_STATE_LABELS`): its own end, the
    other end and the bag floor centre in its TCP frame, who holds the bar, its gripper."""
    tcp = state.tcps[arm]
    points = np.stack([state.ends[arm], state.ends[1 - arm], state.bag])
    local = (points - tcp[:3, 3]) @ tcp[:3, :3]
    flags = [float(state.held[arm]), float(state.held[1 - arm]), float(state.closed[arm])]
    return np.concatenate([local.ravel(), flags]).astype(np.float32)
