"""The errors of robopocket_ros.nodes.kit."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class ParameterError(RobopocketError):
    """A parameter value of the wrong type, or a config field that cannot be a parameter."""


class UnknownParameterError(ParameterError):
    """An override of a parameter the node does not declare."""


class GraphQueryError(RobopocketError):
    """The ROS graph did not answer a command-line query: no such node, or its parameter
    services timed out."""
