"""Trajectories that travel between rooms: foresight, replay, recorded TCP paths."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry import GeometryError, check_matrix
from robopocket_ros.util.json_text import parse_object
from robopocket_ros.wire.errors import WireError


@dataclass(frozen=True)
class Trajectory:
    """TCP waypoints in ``frame_id`` with gripper widths; waypoint i is at start + i·dt."""

    poses: npt.NDArray[np.float64]      # (N, 4, 4)
    widths: npt.NDArray[np.float64]     # (N,) metres
    dt: float                           # seconds between waypoints
    start_stamp_ns: int = 0             # target time of waypoint 0
    frame_id: str = 'world'

    def __post_init__(self) -> None:
        poses = check_matrix(self.poses)
        widths = np.asarray(self.widths, dtype=np.float64)
        if poses.ndim != 3:
            raise GeometryError(f'trajectory poses must be (N, 4, 4), got {poses.shape}')
        if widths.shape != (poses.shape[0],):
            raise GeometryError(
                f'trajectory has {poses.shape[0]} poses but widths of shape {widths.shape}'
            )
        if not np.all(np.isfinite(widths)):
            raise GeometryError('trajectory widths must be finite')
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise GeometryError(f'trajectory dt must be positive, got {self.dt}')
        object.__setattr__(self, 'poses', poses)
        object.__setattr__(self, 'widths', widths)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def stamps_ns(self) -> npt.NDArray[np.int64]:
        """Target time of each waypoint."""
        return self.start_stamp_ns + np.round(np.arange(len(self)) * self.dt * 1e9).astype(
            np.int64)


@dataclass(frozen=True)
class ForesightPath:
    """The path half of a foresight (``foresight/path``): TCP poses and the target time of
    each, keyed by ``stamp_ns``, the stamp of the frame the query was predicted from."""

    stamp_ns: int
    poses: npt.NDArray[np.float64]      # (N, 4, 4)
    stamps_ns: npt.NDArray[np.int64]    # (N,) target time of each pose
    frame_id: str = 'world'

    def __post_init__(self) -> None:
        poses = check_matrix(self.poses)
        stamps = np.asarray(self.stamps_ns, dtype=np.int64)
        if poses.ndim != 3 or poses.shape[0] == 0:
            raise GeometryError(f'foresight path poses must be (N ≥ 1, 4, 4), got {poses.shape}')
        if stamps.shape != (poses.shape[0],):
            raise GeometryError(f'foresight path has {poses.shape[0]} poses but stamps of '
                                f'shape {stamps.shape}')
        object.__setattr__(self, 'poses', poses)
        object.__setattr__(self, 'stamps_ns', stamps)

    def __len__(self) -> int:
        return int(self.poses.shape[0])


OPTIONAL = ('spread', 'gripper_disagreement', 'samples', 'rig', 'partner')
"""ForesightMeta keys left out of the JSON when None."""


@dataclass(frozen=True)
class ForesightMeta:
    """What a foresight carries besides its path (JSON on ``foresight/meta``); ``stamp_ns``
    (the stamp of the frame the query was predicted from) is the key it shares with its
    :class:`ForesightPath`."""

    query: int
    stamp_ns: int
    model_version: str | None
    widths: list[float]
    dt: float
    exec_horizon: int
    server_latency_ms: float
    extra: dict[str, Any] = field(default_factory=dict)
    spread: list[float] | None = None
    """Per waypoint, how far the policy's sampled plans lie apart (metres; None: one
    sample, no spread)."""
    gripper_disagreement: list[float] | None = None
    """Per waypoint, 0 when all samples agree on open or closed, 1 at an even split."""
    samples: list[list[list[float]]] | None = None
    """Every sampled plan's waypoints, K × N wire poses ``[x, y, z, qx, qy, qz, qw]``
    (world); None when only one was drawn."""
    rig: str | None = None
    """A rig query's foresight: the rig (None: a query of this device alone)."""
    partner: str | None = None
    """A rig query's foresight: the device of the rig's other arm, whose foresight of the
    same query carries the same ``query`` and ``model_version``."""

    def to_json(self) -> str:
        """Compact JSON for a std_msgs/String; the optional fields only when set (a
        foresight of one sample and one device reads as before they existed)."""
        obj = {k: v for k, v in asdict(self).items() if v is not None or k not in OPTIONAL}
        return json.dumps(obj, separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> ForesightMeta:
        """Parse foresight metadata (raises WireError when malformed).

        The ``frame_seq`` that metadata recorded before the keyed pairing carried is ignored.
        """
        obj = parse_object(text, 'foresight meta', WireError)
        obj.pop('frame_seq', None)
        try:
            meta = cls(**obj)
        except TypeError as exc:
            raise WireError(f'foresight meta fields do not fit: {exc}') from exc
        for key in ('query', 'stamp_ns'):
            value = getattr(meta, key)
            if not isinstance(value, int) or isinstance(value, bool):
                raise WireError(f'foresight meta {key} must be an integer, got {value!r}')
        for key in ('rig', 'partner'):
            value = getattr(meta, key)
            if value is not None and not isinstance(value, str):
                raise WireError(f'foresight meta {key} must be a string, got {value!r}')
        meta.check_uncertainty()
        return meta

    def check_uncertainty(self) -> None:
        """Raise WireError unless spread, disagreement and samples fit the waypoints."""
        waypoints = len(self.widths)
        for key in ('spread', 'gripper_disagreement'):
            values = getattr(self, key)
            if values is None:
                continue
            if (not isinstance(values, list) or len(values) != waypoints
                    or not all(_finite_number(v) and v >= 0 for v in values)):
                raise WireError(f'foresight meta {key} must be {waypoints} non-negative '
                                'numbers, one per waypoint')
        if self.samples is None:
            return
        if not isinstance(self.samples, list) or not all(
                isinstance(plan, list) and len(plan) == waypoints
                and all(isinstance(p, list) and len(p) == 7 and all(map(_finite_number, p))
                        for p in plan)
                for plan in self.samples):
            raise WireError(f'foresight meta samples must be plans of {waypoints} poses '
                            '[x, y, z, qx, qy, qz, qw]')


def _finite_number(value: object) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and bool(np.isfinite(value)))
