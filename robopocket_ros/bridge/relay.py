"""What the bridge relays back to phones, built from what other nodes publish (pure)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np

from robopocket_ros.geometry import GeometryError, matrix_from_pose7, world_to_arkit
from robopocket_ros.protocol import (
    EpisodeAck,
    Feedback,
    Foresight,
    ProtocolError,
    Replay,
    parse_server,
    poses_to_wire,
)
from robopocket_ros.trajectory import ForesightMeta, Trajectory
from robopocket_ros.verdict import Verdict


class RelayError(ValueError):
    """A message from another node that cannot be relayed to a phone (logged, dropped)."""


def foresight_message(path: Trajectory, meta: ForesightMeta, frame_seq: int) -> Foresight:
    """A ``foresight`` of a world-frame path: TCP poses back in ARKit world, for the phone's
    frame ``frame_seq`` (the one published at ``meta.stamp_ns``)."""
    if path.frame_id != 'world':
        raise RelayError(f"foresight path must be in 'world', got {path.frame_id!r}")
    if len(meta.widths) != len(path):
        raise RelayError(f'foresight meta has {len(meta.widths)} widths for a path of '
                         f'{len(path)} poses')
    return Foresight(
        query=int(meta.query), frame_seq=int(frame_seq), model_version=meta.model_version,
        poses=poses_to_wire(world_to_arkit(path.poses)),
        gripper=tuple(float(w) for w in meta.widths), dt=float(meta.dt),
        exec_horizon=int(meta.exec_horizon),
        server_latency_ms=max(0.0, float(meta.server_latency_ms)))


def feedback_message(verdict: Verdict, seq: int) -> Feedback:
    """A ``feedback`` of a validator verdict on the phone's frame ``seq``."""
    joints = None if verdict.joints is None else tuple(float(j) for j in verdict.joints)
    return Feedback(seq=seq, valid=verdict.valid, reasons=tuple(verdict.reasons),
                    joints=joints)


def _checked(kind: str, obj: Any) -> Any:
    """Run a server message through the protocol's own checks, so a phone gets nothing bad."""
    if not isinstance(obj, Mapping):
        raise RelayError(f'{kind} JSON must be an object, got {type(obj).__name__}')
    try:
        return parse_server({**obj, 'type': kind})
    except ProtocolError as exc:
        raise RelayError(f'{kind} cannot go to a phone: {exc.message}') from exc


def episode_ack_message(obj: Any) -> EpisodeAck:
    """An ``episode_ack`` of the dataset writer's JSON, forwarded field by field."""
    ack: EpisodeAck = _checked('episode_ack', obj)
    return ack


def replay_message(obj: Any) -> Replay:
    """A ``replay`` of the dataset writer's JSON: poses turned from ROS world to ARKit world."""
    if not isinstance(obj, Mapping):
        raise RelayError(f'replay JSON must be an object, got {type(obj).__name__}')
    poses = obj.get('poses')
    try:
        world = matrix_from_pose7(np.asarray(poses, dtype=np.float64).reshape(-1, 7))
    except (GeometryError, ValueError, TypeError) as exc:
        raise RelayError(f'replay poses must be [[x, y, z, qx, qy, qz, qw], ...]: {exc}'
                         ) from exc
    arkit = [list(p) for p in poses_to_wire(world_to_arkit(world))]
    replay: Replay = _checked('replay', {**obj, 'poses': arkit})
    if not len(replay.poses) == len(replay.gripper) == len(replay.valid):
        raise RelayError(f'replay has {len(replay.poses)} poses, {len(replay.gripper)} '
                         f'widths and {len(replay.valid)} valid flags: they must agree')
    return replay


class FrameIndex:
    """The phone's ``seq`` of each recent frame, by the server stamp it was published with.

    Other nodes know a frame only by its stamp (the validator's verdicts, the inference
    node's foresight); the phone knows it by ``seq``. Thread-safe: the server thread adds,
    the executor thread looks up.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self._seqs: OrderedDict[int, int] = OrderedDict()
        self._capacity = capacity
        self._lock = threading.Lock()

    def add(self, stamp_ns: int, seq: int) -> None:
        """Remember a published frame."""
        with self._lock:
            self._seqs[stamp_ns] = seq
            while len(self._seqs) > self._capacity:
                self._seqs.popitem(last=False)

    def seq_of(self, stamp_ns: int) -> int:
        """The phone seq of the frame published at ``stamp_ns``; RelayError if unknown."""
        with self._lock:
            seq = self._seqs.get(stamp_ns)
        if seq is None:
            raise RelayError(f'no recent frame was published at stamp {stamp_ns}')
        return seq


class FeedbackThrottle:
    """At most ``rate_hz`` feedbacks per second, but a change of ``valid`` goes at once."""

    def __init__(self, rate_hz: float) -> None:
        self._min_gap_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self._last_ns: int | None = None
        self._last_valid: bool | None = None

    def admit(self, valid: bool, now_ns: int) -> bool:
        """Whether a feedback with this ``valid`` flag goes out now."""
        changed = valid != self._last_valid
        if (not changed and self._last_ns is not None
                and now_ns - self._last_ns < self._min_gap_ns):
            return False
        self._last_ns = now_ns
        self._last_valid = valid
        return True


class ForesightPairer:
    """Pairs a foresight path with its metadata (two topics): the next of each, in order."""

    def __init__(self) -> None:
        self._path: Trajectory | None = None
        self._meta: ForesightMeta | None = None

    def add_path(self, path: Trajectory) -> tuple[Trajectory, ForesightMeta] | None:
        """Take a path; the pair when its metadata is already here."""
        self._path = path
        return self._pop()

    def add_meta(self, meta: ForesightMeta) -> tuple[Trajectory, ForesightMeta] | None:
        """Take metadata; the pair when its path is already here."""
        self._meta = meta
        return self._pop()

    def _pop(self) -> tuple[Trajectory, ForesightMeta] | None:
        if self._path is None or self._meta is None:
            return None
        pair = self._path, self._meta
        self._path = self._meta = None
        return pair
