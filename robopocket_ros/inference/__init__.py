"""The inference server's core (no ROS): per-device sessions, query rules, rig queries, the
model worker."""

from robopocket_ros.inference.errors import InferenceError
from robopocket_ros.inference.rig import ArmInput, Pairing, RigInput, RigPairing
from robopocket_ros.inference.server import (
    ArmForesight,
    InferenceServer,
    ModelEvent,
    QueryRequest,
    QueryResult,
    foresight_trajectory,
    query_seeds,
)
from robopocket_ros.inference.session import QUERY_POLICIES, DeviceSession, Plan, QueryRules

__all__ = [
    'QUERY_POLICIES',
    'ArmForesight',
    'ArmInput',
    'DeviceSession',
    'InferenceError',
    'InferenceServer',
    'ModelEvent',
    'Pairing',
    'Plan',
    'QueryRequest',
    'QueryResult',
    'QueryRules',
    'RigInput',
    'RigPairing',
    'foresight_trajectory',
    'query_seeds',
]
