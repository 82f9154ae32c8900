"""The simulator's scene state relative to the gripper: the ``sim_state`` frame extra.

SIMULATION ONLY: a real phone has no such sensor. The simulated phone sends it as the
frame's ``extras['sim_state']`` so that a low-dimensional policy can learn in CPU minutes
(in the prototype, docs/design.md: positions relative to the gripper generalised, absolute
ones memorised the training layouts). Every position is expressed in the TCP frame, so the
vector is unchanged when the whole scene and the gripper move together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.geometry import invert
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.world import BLOCK_NAMES, N_BLOCKS, FloatArray, SceneState

SIM_STATE_EXTRA = 'sim_state'
"""Name of the extras stream (``/<device>/extras/sim_state`` on the bridge)."""

SIM_STATE_SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                                 extras=(SIM_STATE_EXTRA,))
"""The low-dimensional simulation policy input: TCP pose, gripper width and ``sim_state``."""


def sim_state_labels() -> tuple[str, ...]:
    """Name of each value of the vector, in order."""
    labels: list[str] = []
    for name in BLOCK_NAMES:
        labels += [f'{name}_block_{a}' for a in 'xyz'] + [f'{name}_held', f'{name}_in_box']
    for name in BLOCK_NAMES:
        labels += [f'{name}_box_{a}' for a in 'xyz']
    labels += [f'next_{name}' for name in BLOCK_NAMES] + ['next_done', 'gripper_closed']
    return tuple(labels)


SIM_STATE_LABELS = sim_state_labels()
SIM_STATE_DIM = len(SIM_STATE_LABELS)
"""29 values: per block TCP-frame position, held, in own box; per box TCP-frame position;
the next block to sort (one-hot R, G, B, done); gripper closed."""


def encode_sim_state(scene: SceneState) -> npt.NDArray[np.float32]:
    """The ``sim_state`` vector (float32, :data:`SIM_STATE_DIM`) of a scene."""
    to_tcp = invert(scene.tcp)
    blocks = scene.blocks @ to_tcp[:3, :3].T + to_tcp[:3, 3]
    boxes = scene.boxes @ to_tcp[:3, :3].T + to_tcp[:3, 3]
    held = np.arange(N_BLOCKS) == scene.held
    per_block = np.concatenate([blocks, held[:, None], scene.in_own_box[:, None]], axis=1)
    nxt = np.zeros(N_BLOCKS + 1)
    nxt[scene.next_block] = 1.0
    out = np.concatenate([per_block.ravel(), boxes.ravel(), nxt, [float(scene.closed)]])
    return out.astype(np.float32)


@dataclass(frozen=True, eq=False)
class SimStateView:
    """A decoded ``sim_state`` vector: positions in the TCP frame and the discrete state."""

    blocks: FloatArray                  # (3, 3) in the TCP frame
    boxes: FloatArray                   # (3, 3) in the TCP frame
    held: int
    in_own_box: npt.NDArray[np.bool_]   # (3,)
    closed: bool


def decode_sim_state(vector: npt.ArrayLike) -> SimStateView:
    """Inverse of :func:`encode_sim_state` (flags are read as > 0.5)."""
    v = np.asarray(vector, dtype=np.float64).ravel()
    if v.shape != (SIM_STATE_DIM,):
        raise SimError(f'sim_state must have {SIM_STATE_DIM} values, got {v.shape[0]}')
    per_block = v[:5 * N_BLOCKS].reshape(N_BLOCKS, 5)
    boxes = v[5 * N_BLOCKS:8 * N_BLOCKS].reshape(N_BLOCKS, 3)
    held = np.flatnonzero(per_block[:, 3] > 0.5)
    return SimStateView(blocks=per_block[:, :3].copy(), boxes=boxes.copy(),
                        held=int(held[0]) if held.size else -1,
                        in_own_box=per_block[:, 4] > 0.5, closed=bool(v[-1] > 0.5))
