"""The errors of robopocket_ros.nodes.kit."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class ParameterError(RobopocketError):
    """A parameter value of the wrong type, or a config field that cannot be a parameter."""


class UnknownParameterError(ParameterError):
    """An override of a parameter the node does not declare."""
