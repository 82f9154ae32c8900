"""What the bridge relays back to phones, built from what other nodes publish (pure)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robopocket_ros.bridge.errors import BridgeError, RelayError
from robopocket_ros.domain.trajectory import ForesightMeta, ForesightPath
from robopocket_ros.domain.verdict import Verdict
from robopocket_ros.geometry import GeometryError, matrix_from_pose7, world_to_arkit
from robopocket_ros.protocol import (
    EpisodeAck,
    Feedback,
    Foresight,
    Pose7,
    ProtocolError,
    Replay,
    parse_server,
    poses_to_wire,
    to_wire,
)


def foresight_message(path: ForesightPath, meta: ForesightMeta, frame_seq: int) -> Foresight:
    """The phone's ``foresight`` of the two halves of one key: the path's world TCP poses
    back in ARKit world and the meta's widths, spread, gripper disagreement and sampled
    plans (in ARKit world too), for the phone's frame ``frame_seq``. It passes the
    protocol's own checks, or RelayError says why not."""
    if path.stamp_ns != meta.stamp_ns:
        raise RelayError(f'foresight path of stamp {path.stamp_ns} and meta of stamp '
                         f'{meta.stamp_ns} (query {meta.query}) are not one foresight')
    if path.frame_id != 'world':
        raise RelayError(f"foresight path must be in 'world', got {path.frame_id!r}")
    if len(meta.widths) != len(path):
        raise RelayError(f'foresight meta of query {meta.query} has {len(meta.widths)} '
                         f'widths for a path of {len(path)} poses')
    message = Foresight(
        query=int(meta.query), frame_seq=int(frame_seq), model_version=meta.model_version,
        poses=poses_to_wire(world_to_arkit(path.poses)),
        gripper=tuple(float(w) for w in meta.widths), dt=float(meta.dt),
        exec_horizon=int(meta.exec_horizon),
        server_latency_ms=max(0.0, float(meta.server_latency_ms)),
        spread=_floats(meta.spread), gripper_disagreement=_floats(meta.gripper_disagreement),
        samples=None if meta.samples is None else _plans_in_arkit(meta.samples))
    foresight: Foresight = _checked('foresight', to_wire(message))
    return foresight


def _floats(values: list[float] | None) -> tuple[float, ...] | None:
    return None if values is None else tuple(float(v) for v in values)


def _plans_in_arkit(plans: list[list[list[float]]]) -> tuple[tuple[Pose7, ...], ...]:
    """K plans of N world wire poses as ARKit world wire poses."""
    if not plans:
        return ()
    try:
        world = matrix_from_pose7(np.asarray(plans, dtype=np.float64).reshape(-1, 7))
    except (GeometryError, ValueError) as exc:
        raise RelayError(f'foresight samples must be plans of [x, y, z, qx, qy, qz, qw]: {exc}'
                         ) from exc
    poses = poses_to_wire(world_to_arkit(world))
    n = len(poses) // len(plans)
    return tuple(poses[k * n:(k + 1) * n] for k in range(len(plans)))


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


@dataclass
class _Halves:
    """The halves of one key still waiting for their other half, each kind oldest first."""

    paths: list[ForesightPath] = field(default_factory=list)
    metas: list[ForesightMeta] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not self.paths and not self.metas


class ForesightPairer:
    """Joins the two halves of each foresight (``foresight/path``, ``foresight/meta``) by
    their key, the stamp of the frame the query was predicted from, and within one key by
    query, in either order.

    The path carries no query id; the meta does. Each topic arrives in publish order and
    the inference node publishes each query's meta and path together, so the halves of one
    key pair oldest query first: two queries of one frame (an intervene re-query) pair
    query by query, never crosswise. A device's keys never decrease, so when a key comes
    whole, a half still waiting with an older key has lost its other half: it is dropped.
    At most ``capacity`` keys wait, and ``capacity`` halves of one kind per key (the oldest
    go first). ``dropped`` counts the halves dropped unmatched, ``last_dropped`` says which
    was last. A lost half thus costs its own foresight only.
    """

    def __init__(self, capacity: int = 16) -> None:
        if capacity < 1:
            raise BridgeError(f'capacity must be ≥ 1, got {capacity}')
        self._capacity = capacity
        self._waiting: OrderedDict[int, _Halves] = OrderedDict()
        self.dropped = 0
        self.last_dropped = ''

    def add_path(self, path: ForesightPath) -> tuple[ForesightPath, ForesightMeta] | None:
        """Take a path; the pair when a meta of its key waits (the oldest query's)."""
        halves = self._halves(path.stamp_ns)
        if halves.metas:
            return self._pair(path.stamp_ns, path, halves.metas.pop(0))
        halves.paths.append(path)
        if len(halves.paths) > self._capacity:
            halves.paths.pop(0)
            self._drop(f'the path of stamp {path.stamp_ns}: more than {self._capacity} '
                       'paths of its stamp wait')
        self._bound()
        return None

    def add_meta(self, meta: ForesightMeta) -> tuple[ForesightPath, ForesightMeta] | None:
        """Take a meta; the pair when a path of its key waits (the oldest)."""
        halves = self._halves(meta.stamp_ns)
        if halves.paths:
            return self._pair(meta.stamp_ns, halves.paths.pop(0), meta)
        halves.metas.append(meta)
        halves.metas.sort(key=lambda m: m.query)
        if len(halves.metas) > self._capacity:
            old = halves.metas.pop(0)
            self._drop(f'the meta of query {old.query} of stamp {meta.stamp_ns}: more than '
                       f'{self._capacity} metas of its stamp wait')
        self._bound()
        return None

    def _halves(self, key: int) -> _Halves:
        halves = self._waiting.get(key)
        if halves is None:
            halves = self._waiting[key] = _Halves()
        return halves

    def _pair(self, key: int, path: ForesightPath, meta: ForesightMeta
              ) -> tuple[ForesightPath, ForesightMeta]:
        if self._waiting[key].empty:
            del self._waiting[key]
        for stale in [k for k in self._waiting if k < key]:
            self._drop_waiting(stale, f'the foresight of stamp {key} came whole after it')
        return path, meta

    def _bound(self) -> None:
        while len(self._waiting) > self._capacity:
            self._drop_waiting(next(iter(self._waiting)),
                               f'more than {self._capacity} foresights are incomplete')

    def _drop_waiting(self, key: int, why: str) -> None:
        halves = self._waiting.pop(key)
        for _ in halves.paths:
            self._drop(f'the path of stamp {key}: {why}')
        for meta in halves.metas:
            self._drop(f'the meta of query {meta.query} of stamp {key}: {why}')

    def _drop(self, what: str) -> None:
        self.dropped += 1
        self.last_dropped = what
