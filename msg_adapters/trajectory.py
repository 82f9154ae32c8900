"""Trajectories ↔ nav_msgs/Path (+ ForesightMeta JSON) and the RViz/Foxglove "coins".

A Path holds one PoseStamped per waypoint, stamped at its target time; the gripper widths
and the rest of a foresight travel beside it as :class:`ForesightMeta` in a std_msgs/String,
keyed like the Path's header by the stamp of the frame the query was predicted from.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from geometry_msgs.msg import Point
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header, String
from visualization_msgs.msg import Marker, MarkerArray

from robopocket_ros.domain.trajectory import ForesightMeta, ForesightPath, Trajectory
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.time import from_time_msg, to_time_msg
from robopocket_ros.wire.decode import pose_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

COIN_DIAMETER = 0.02
COIN_MAX_DIAMETER = 0.1
"""A coin grows with its waypoint's spread (diameter 2 cm + 2·spread) up to this (m)."""
SPREAD_RED_M = 0.05
"""At this spread (m) and above a coin is all red; below, its colour goes linearly from
the width colour to red."""
LINE_WIDTH = 0.004
_CLOSED = (0.9, 0.2, 0.2)
_OPEN = (0.2, 0.8, 0.3)
_UNSURE = (1.0, 0.0, 0.0)
_LINE = ColorRGBA(r=0.2, g=0.6, b=1.0, a=0.8)


def trajectory_to_path(traj: Trajectory, stamp_ns: int | None = None) -> Path:
    """A Path in ``traj.frame_id``: waypoint i stamped at ``start_stamp_ns + i·dt``; the
    header is stamped ``stamp_ns`` (default: waypoint 0's time). A foresight's path carries
    the stamp of the frame it was predicted from: the key it shares with its meta."""
    stamps = traj.stamps_ns()
    header_stamp = traj.start_stamp_ns if stamp_ns is None else stamp_ns
    path = Path(header=Header(stamp=to_time_msg(header_stamp), frame_id=traj.frame_id))
    path.poses = [pose_stamped_to_msg(pose, int(stamp), traj.frame_id)
                  for pose, stamp in zip(traj.poses, stamps, strict=True)]
    return path


def foresight_path_from_msg(path: Path) -> ForesightPath:
    """The path half of a foresight: its poses and their stamps, keyed by the header stamp."""
    frame_id = str(path.header.frame_id)
    poses, stamps = [], []
    for i, stamped in enumerate(path.poses):
        pose, stamp, pose_frame = pose_of(stamped)
        if pose_frame not in ('', frame_id):
            raise AdapterError(f'path is in {frame_id!r} but pose {i} is in {pose_frame!r}')
        poses.append(pose)
        stamps.append(stamp)
    if not poses:
        raise AdapterError('path has no poses')
    return ForesightPath(stamp_ns=from_time_msg(path.header.stamp), poses=np.stack(poses),
                         stamps_ns=np.asarray(stamps, dtype=np.int64), frame_id=frame_id)


def _dt_of(t: npt.NDArray[np.int64], dt: float | None) -> float:
    """The seconds between evenly spaced waypoint stamps ``t`` (``dt`` when only one)."""
    if len(t) < 2:
        if dt is None:
            raise AdapterError('a path of one pose does not say its dt: pass dt')
        return dt
    steps = np.diff(t)
    if np.any(steps <= 0):
        raise AdapterError(f'path stamps must increase, got steps {steps.tolist()} ns')
    step_ns = (t[-1] - t[0]) / (len(t) - 1)
    expected = t[0] + np.round(np.arange(len(t)) * step_ns).astype(np.int64)
    if np.abs(t - expected).max() > 1:
        raise AdapterError(f'path stamps are not evenly spaced (steps {steps.tolist()} ns)')
    if dt is not None and abs(dt * 1e9 - step_ns) > 1:
        raise AdapterError(f'dt {dt} s disagrees with the path stamps ({step_ns} ns apart)')
    return float(step_ns) / 1e9


def trajectory_from_path(
    path: Path, widths: npt.ArrayLike, dt: float | None = None
) -> Trajectory:
    """The Trajectory of a Path and its gripper widths (one per pose).

    ``dt`` comes from the stamps, which must be evenly spaced; a path of one pose cannot
    say its dt, so pass ``dt`` for it (when given for longer paths, the stamps must agree).
    """
    half = foresight_path_from_msg(path)
    return Trajectory(poses=half.poses, widths=np.asarray(widths, dtype=np.float64),
                      dt=_dt_of(half.stamps_ns, dt), start_stamp_ns=int(half.stamps_ns[0]),
                      frame_id=half.frame_id)


def foresight_meta_to_msg(meta: ForesightMeta) -> String:
    """A String holding the foresight metadata as compact JSON."""
    return String(data=meta.to_json())


def foresight_meta_from_msg(msg: String) -> ForesightMeta:
    """The ForesightMeta of a String; raises AdapterError when the JSON does not fit."""
    try:
        return ForesightMeta.from_json(msg.data)
    except WireError as exc:
        raise AdapterError(f'foresight meta is malformed: {exc}') from exc


def _blend(a: Sequence[float], b: Sequence[float], f: float) -> tuple[float, ...]:
    f = min(max(f, 0.0), 1.0)
    return tuple(x + f * (y - x) for x, y in zip(a, b, strict=True))


def _coin_colour(width: float, max_width: float, spread: float) -> ColorRGBA:
    r, g, b = _blend(_blend(_CLOSED, _OPEN, width / max_width), _UNSURE,
                     spread / SPREAD_RED_M)
    return ColorRGBA(r=r, g=g, b=b, a=0.9)


def trajectory_to_markers(
    traj: Trajectory, ns: str, stamp_ns: int, *, max_width: float = GRIPPER_STROKE_M,
    spread: npt.ArrayLike | None = None
) -> MarkerArray:
    """DELETEALL, then a sphere per waypoint coloured red (closed) to green (``max_width``
    open), then a line strip through the waypoints (when there are two or more).

    With ``spread`` (metres per waypoint, the sampled plans' spread) each sphere's diameter
    is 2 cm + 2·spread (at most :data:`COIN_MAX_DIAMETER`) and its colour goes from the
    width colour to red as the spread nears :data:`SPREAD_RED_M`; without, every sphere is
    2 cm.
    """
    if not max_width > 0:
        raise AdapterError(f'max_width must be positive, got {max_width}')
    spreads = np.zeros(len(traj)) if spread is None else np.asarray(spread, dtype=np.float64)
    if spreads.shape != (len(traj),) or not np.all(np.isfinite(spreads) & (spreads >= 0)):
        raise AdapterError(f'spread must be {len(traj)} non-negative numbers, one per '
                           f'waypoint, got shape {spreads.shape}')
    header = Header(stamp=to_time_msg(stamp_ns), frame_id=traj.frame_id)
    markers = [Marker(header=header, ns=ns, id=0, action=Marker.DELETEALL)]
    points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in traj.poses[:, :3, 3]]
    for i, (point, width, unsure) in enumerate(zip(points, traj.widths, spreads,
                                                    strict=True)):
        coin = Marker(header=header, ns=ns, id=i, type=Marker.SPHERE, action=Marker.ADD,
                      color=_coin_colour(float(width), max_width, float(unsure)))
        coin.pose.position = point
        coin.pose.orientation.w = 1.0
        coin.scale.x = coin.scale.y = coin.scale.z = min(COIN_DIAMETER + 2.0 * float(unsure),
                                                         COIN_MAX_DIAMETER)
        markers.append(coin)
    if len(points) >= 2:
        line = Marker(header=header, ns=ns, id=len(points), type=Marker.LINE_STRIP,
                      action=Marker.ADD, points=points, color=_LINE)
        line.pose.orientation.w = 1.0
        line.scale.x = LINE_WIDTH
        markers.append(line)
    return MarkerArray(markers=markers)
