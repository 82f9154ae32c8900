"""What the inference node publishes for one device's part of an answer, as plain values:
the foresight's meta and, with K sampled plans, the uncertainty report (docs/topics.md).

Both carry the query frame's stamp, the key the bridge pairs a path with its meta by.
"""

from __future__ import annotations

from typing import Any

from robopocket_ros.domain.trajectory import ForesightMeta
from robopocket_ros.geometry import matrix_to_pose7
from robopocket_ros.inference.server import ArmForesight, QueryResult


def _spread(part: ArmForesight) -> list[float] | None:
    unsure = part.uncertainty
    return None if unsure is None else [round(float(v), 6) for v in unsure.spread]


def foresight_meta(result: QueryResult, part: ArmForesight, rig: str | None = None,
                   partner: str | None = None) -> ForesightMeta:
    """The ``foresight/meta`` of ``part``; a rig query's names its rig and the other arm's
    device."""
    request, traj, unsure = result.request, part.trajectory, part.uncertainty
    return ForesightMeta(
        query=request.query, stamp_ns=part.frame.stamp_ns, model_version=result.model_version,
        widths=[float(w) for w in traj.widths], dt=traj.dt,
        exec_horizon=result.exec_horizon, server_latency_ms=round(result.latency_ms, 3),
        extra={'device': part.device, 'trigger': request.trigger,
               'model_ms': round(result.model_ms, 3), 'batch': result.batch_size,
               'queue': result.waiting},
        spread=_spread(part),
        gripper_disagreement=None if unsure is None else [
            float(v) for v in unsure.gripper_disagreement],
        samples=None if unsure is None else [
            matrix_to_pose7(plan.poses).tolist() for plan in unsure.trajectories],
        rig=rig, partner=partner)


def uncertainty_report(result: QueryResult, part: ArmForesight) -> dict[str, Any] | None:
    """The ``foresight/uncertainty`` document of ``part`` (None when one plan was drawn)."""
    unsure = part.uncertainty
    if unsure is None:
        return None
    return {'device': part.device, 'query': result.request.query,
            'stamp_ns': part.frame.stamp_ns, 'model_version': result.model_version,
            'samples': unsure.samples, 'spread': _spread(part),
            'gripper_disagreement': [float(v) for v in unsure.gripper_disagreement],
            'max_spread': round(unsure.max_spread, 6)}
