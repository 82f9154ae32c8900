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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.perceived import OBJECT_NAMES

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
