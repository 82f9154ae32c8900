"""A phone-side memory of detections: the ``object_map`` extra.

SIMULATION ONLY in the sense that the simulated phone computes it, but nothing in it is
privileged: it is made from the two things a phone itself has, the detector's output on
its own camera image (:mod:`~robopocket_ros.sim.perceived`, positions in the TCP frame)
and its own SLAM pose (the TCP pose in the phone's world). Each detection is carried into
the world frame with the pose of the frame it was made in and kept there after the object
leaves the view; every frame reports, per object,

- ``known``: 1 once the object has been detected in this episode, else 0;
- ``x, y, z``: its last detected position, brought into the **current** TCP frame with the
  current pose (what the gripper must do to reach it; relative inputs generalise across
  layouts where absolute ones memorise them);
- ``age_s``: seconds since that detection (capped at ``max_age_s``; ``max_age_s`` while
  unknown).

An object that moves while unseen keeps its old position until it is detected again: the
map never learns anything the detector did not report (a test moves unseen objects and
checks the vector does not change).

The ``map_relations`` extra is what the phone can conclude from that same memory and its
own pose, nothing else: per block, whether its remembered position lies inside the
remembered box of its colour (``<block>_in_box``: horizontally within the box's inside,
vertically within a block of the box's floor) and whether it lies between the fingers
(``<block>_at_fingers``: within ``FINGER_RADIUS`` of the TCP). These are functions of the
``object_map`` vector and the pose, computed where a phone would compute them; a policy
could learn them itself, and the diagnosis (docs/learning.md) is that from 150 demos it
does not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.perceived import OBJECT_NAMES
from robopocket_ros.sim.world import BLOCK_NAMES, N_BLOCKS, TaskGeometry

OBJECT_MAP_EXTRA = 'object_map'
"""Name of the extras stream (``/<device>/extras/object_map`` on the bridge)."""
OBJECT_MAP_SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                                  extras=(OBJECT_MAP_EXTRA,))
"""The non-privileged low-dimensional input with memory: TCP pose, gripper width and
``object_map`` (whose age-0 entries are the current frame's detections)."""
OBJECT_MAP_LABELS: tuple[str, ...] = tuple(
    label for obj in OBJECT_NAMES
    for label in (f'{obj}_known', f'{obj}_x', f'{obj}_y', f'{obj}_z', f'{obj}_age_s'))
OBJECT_MAP_DIM = len(OBJECT_MAP_LABELS)
"""30 values: per object known (0/1), its remembered centre in the TCP frame, its age."""
MAX_AGE_S = 20.0
"""Ages are capped here (and unknown objects read as this old)."""
MAP_RELATIONS_EXTRA = 'map_relations'
"""Name of the relations stream the phone derives from its map."""
MAP_RELATIONS_SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                                     extras=(OBJECT_MAP_EXTRA, MAP_RELATIONS_EXTRA))
"""``object_map`` and the relations the phone reads off it."""
MAP_RELATIONS_LABELS: tuple[str, ...] = tuple(
    f'{block}_{what}' for what in ('in_box', 'at_fingers') for block in BLOCK_NAMES)
MAP_RELATIONS_DIM = len(MAP_RELATIONS_LABELS)
"""6 values: per block in its box (0/1), per block between the fingers (0/1)."""
FINGER_RADIUS = 0.03
"""A remembered block this close (m) to the TCP is read as between the fingers."""

FloatArray = npt.NDArray[np.float64]


@dataclass
class ObjectMap:
    """The memory of one episode: feed it every frame's detection in frame order."""

    max_age_s: float = MAX_AGE_S
    _world: FloatArray = field(default_factory=lambda: np.zeros((len(OBJECT_NAMES), 3)))
    _seen_s: FloatArray = field(default_factory=lambda: np.full(len(OBJECT_NAMES), np.nan))

    def __post_init__(self) -> None:
        if not self.max_age_s > 0:
            raise SimError(f'max_age_s must be positive, got {self.max_age_s}')

    def update(self, detection: npt.ArrayLike, tcp: FloatArray, stamp_s: float
               ) -> npt.NDArray[np.float32]:
        """Take one frame's ``perceived_state`` vector (seen flag and TCP-frame centre per
        object), the frame's TCP pose (4×4, the phone's world) and its time; return the
        ``object_map`` vector of that frame."""
        det = np.asarray(detection, dtype=np.float64).reshape(len(OBJECT_NAMES), 4)
        seen = det[:, 0] > 0.5
        self._world[seen] = det[seen, 1:] @ tcp[:3, :3].T + tcp[:3, 3]
        self._seen_s[seen] = stamp_s
        known = ~np.isnan(self._seen_s)
        to_tcp = np.linalg.inv(tcp)
        relative = (self._world @ to_tcp[:3, :3].T + to_tcp[:3, 3]) * known[:, None]
        age = np.where(known, np.clip(stamp_s - np.nan_to_num(self._seen_s), 0.0,
                                      self.max_age_s), self.max_age_s)
        out = np.concatenate([known[:, None], relative, age[:, None]], axis=1)
        return out.ravel().astype(np.float32)

    def relations(self, tcp: FloatArray, geometry: TaskGeometry | None = None
                  ) -> npt.NDArray[np.float32]:
        """The ``map_relations`` vector of the memory as it is now (after this frame's
        :meth:`update`), for the TCP pose ``tcp`` (4×4, the phone's world, z up) and the
        task's sizes (default :class:`TaskGeometry`)."""
        geometry = geometry or TaskGeometry()
        known = ~np.isnan(self._seen_s)
        blocks, boxes = self._world[:N_BLOCKS], self._world[N_BLOCKS:2 * N_BLOCKS]
        both = known[:N_BLOCKS] & known[N_BLOCKS:2 * N_BLOCKS]
        offset = blocks - boxes
        inside = (np.abs(offset[:, :2]).max(axis=1) < geometry.box_inner_half) & (
            np.abs(offset[:, 2]) < geometry.block_size)
        at_fingers = known[:N_BLOCKS] & (
            np.linalg.norm(blocks - tcp[:3, 3], axis=1) < FINGER_RADIUS)
        return np.concatenate([both & inside, at_fingers]).astype(np.float32)
