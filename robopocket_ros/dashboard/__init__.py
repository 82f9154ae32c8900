"""The fleet dashboard's core: what a lab's collection session looks like, as one snapshot
(docs/dashboard.md). The phone bridge node feeds it from the topics and serves it."""

from robopocket_ros.bridge.session import SessionView
from robopocket_ros.dashboard.board import FleetBoard

__all__ = ['FleetBoard', 'SessionView']
