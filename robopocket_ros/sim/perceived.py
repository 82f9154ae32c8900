"""What a colour detector on the wrist camera could report: the ``perceived_state`` extra.

SIMULATION ONLY, like ``sim_state`` (a real phone sends neither), but with no privileged
information: for each object (the three blocks, then the three boxes, told apart by
colour) a seen flag and, when seen, its centre in the TCP frame with Gaussian noise. An
object is seen when its centre lies in front of the wrist camera (:class:`CameraMount`),
projects into the image (:data:`DEFAULT_CAMERA`) and is at most ``max_range`` away; a seen
object is still missed with probability ``dropout``. Unseen objects read as flag 0 and
zeros. Nothing else: no held or in-box flags, no next block, no task phase, and not the
gripper width (the observation's gripper field carries it). No occlusion is modelled.

The noise is a function of the layout seed and the control step, so the same rollout gives
the same values; the frames between two control steps (30 Hz) share their step's draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.geometry import invert
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.render import DEFAULT_CAMERA, CameraMount, project_points
from robopocket_ros.sim.world import BLOCK_NAMES, N_BLOCKS, SceneState

PERCEIVED_STATE_EXTRA = 'perceived_state'
"""Name of the extras stream (``/<device>/extras/perceived_state`` on the bridge)."""

PERCEIVED_STATE_SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                                       extras=(PERCEIVED_STATE_EXTRA,))
"""The non-privileged low-dimensional input: TCP pose, gripper width and ``perceived_state``."""

OBJECT_NAMES: tuple[str, ...] = (tuple(f'{name}_block' for name in BLOCK_NAMES)
                                 + tuple(f'{name}_box' for name in BLOCK_NAMES))
"""The detected objects, in vector order."""
PERCEIVED_STATE_LABELS: tuple[str, ...] = tuple(
    label for obj in OBJECT_NAMES for label in (f'{obj}_seen', f'{obj}_x', f'{obj}_y',
                                                f'{obj}_z'))
PERCEIVED_STATE_DIM = len(PERCEIVED_STATE_LABELS)
"""24 values: per object seen (0/1) and its centre in the TCP frame (x, y, z)."""

_NEAR = 0.01
_SALT = 0x9E3779B9
"""Keeps the detector's draws apart from the layout's (both are keyed by the seed)."""
_MASK64 = (1 << 64) - 1


@dataclass(frozen=True, eq=False)
class Detector:
    """The detector model: which objects the wrist camera sees and how exactly."""

    camera: CameraModel = DEFAULT_CAMERA
    mount: CameraMount = field(default_factory=CameraMount)
    max_range: float = 0.8
    """Farthest object centre (m from the camera) that is detected (a block is ~14 px there)."""
    noise_std: float = 0.005
    """Standard deviation (m) of the position noise, per axis."""
    dropout: float = 0.1
    """Probability that an object in view is missed."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range) and self.max_range > 0
                and math.isfinite(self.noise_std) and self.noise_std >= 0
                and 0.0 <= self.dropout < 1.0):
            raise SimError(f'detector needs max_range > 0, noise_std >= 0 and dropout in '
                           f'[0, 1): got {self.max_range}, {self.noise_std}, {self.dropout}')

    def in_view(self, scene: SceneState) -> npt.NDArray[np.bool_]:
        """Which objects (:data:`OBJECT_NAMES` order) the camera sees, before dropouts."""
        centres = np.concatenate([scene.blocks, scene.boxes])
        to_cam = invert(self.mount.optical_pose(scene.tcp))
        optical = centres @ to_cam[:3, :3].T + to_cam[:3, 3]
        seen: npt.NDArray[np.bool_] = ((optical[:, 2] > _NEAR)
                                       & (np.linalg.norm(optical, axis=1) <= self.max_range))
        pix = project_points(self.camera, optical[seen])
        inside = ((pix[:, 0] >= 0) & (pix[:, 0] < self.camera.width)
                  & (pix[:, 1] >= 0) & (pix[:, 1] < self.camera.height))
        seen[np.flatnonzero(seen)] = inside
        return seen

    def encode(self, scene: SceneState, seed: int) -> npt.NDArray[np.float32]:
        """The ``perceived_state`` vector (float32, :data:`PERCEIVED_STATE_DIM`) of ``scene``
        in the episode of layout ``seed``."""
        rng = np.random.default_rng([_SALT, seed & _MASK64, scene.step & _MASK64])
        noise = rng.normal(0.0, self.noise_std, size=(2 * N_BLOCKS, 3))
        kept = rng.random(2 * N_BLOCKS) >= self.dropout
        seen = self.in_view(scene) & kept
        to_tcp = invert(scene.tcp)
        centres = np.concatenate([scene.blocks, scene.boxes])
        relative = centres @ to_tcp[:3, :3].T + to_tcp[:3, 3] + noise
        out = np.concatenate([seen[:, None], relative * seen[:, None]], axis=1)
        return out.ravel().astype(np.float32)


DEFAULT_DETECTOR = Detector()
"""The documented detector (docs/simulation.md, *Observations*)."""


def encode_perceived_state(scene: SceneState, seed: int,
                           detector: Detector = DEFAULT_DETECTOR) -> npt.NDArray[np.float32]:
    """The ``perceived_state`` vector of ``scene`` in the episode of layout ``seed``."""
    return detector.encode(scene, seed)
