"""A rig's two arms in one world: the left phone's (docs/rigs.md, *World alignment*).

Each phone tracks itself in its own AR world. The rig's world is the left arm's; the right
arm's poses reach it through the rig's world alignment ``T`` (the right phone's world in
the left phone's, ``p_left = T · p_right``, published on ``/rig/<rig>/right_world_in_left``).
Without an alignment both phones are taken to share one world (the simulation, a shared AR
session). The inference node and the dataset side both call :func:`rig_in_left_world`
before ``build_observation``, so a bimanual policy sees the same inputs live and offline.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from robopocket_ros.domain.observation import RigFrames, RigReferences, TimedFrame
from robopocket_ros.geometry.poses import FloatArray


def frame_in_world(frame: TimedFrame, world_pose: FloatArray) -> TimedFrame:
    """The frame with its TCP pose moved into another world: ``world_pose @ tcp_pose``
    (``world_pose``: the 4×4 pose of the frame's world in the target world); the rest as
    it is."""
    return dataclasses.replace(frame, tcp_pose=np.asarray(world_pose, dtype=np.float64)
                               @ frame.tcp_pose)


def rig_in_left_world(frames: RigFrames, references: RigReferences | None = None,
                      right_world_in_left: FloatArray | None = None, right: str = 'right'
                      ) -> tuple[dict[str, TimedFrame], dict[str, FloatArray | None]]:
    """A rig's frames and robot bases by arm, each in its phone's own world, in the left
    arm's world: arm ``right``'s TCP pose and robot base are pre-multiplied by
    ``right_world_in_left``, the other arm's stay. None (one shared world): unchanged."""
    out_frames = dict(frames)
    out_refs = dict(references or {})
    if right_world_in_left is None:
        return out_frames, out_refs
    world = np.asarray(right_world_in_left, dtype=np.float64)
    if right in out_frames:
        out_frames[right] = frame_in_world(out_frames[right], world)
    base = out_refs.get(right)
    if base is not None:
        out_refs[right] = world @ base
    return out_frames, out_refs
