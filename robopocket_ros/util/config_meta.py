"""Self-describing settings: a description and a range on each field of a config dataclass.

The core's config dataclasses (``TrackingConfig``, ``FeasibilityConfig``, ``OnlineConfig``,
``BridgeSettings``...) declare their fields with :func:`setting`; the ROS nodes read the
metadata to declare each field as a parameter with a descriptor (``ros2 param describe``).
Validation stays in each dataclass's ``__post_init__``: the range is documentation for
tools, not the check.
"""

from __future__ import annotations

import dataclasses
from typing import Any

DESCRIPTION = 'description'
RANGE = 'range'


def setting(default: Any, description: str, *,
            range: tuple[float, float] | None = None) -> Any:
    """A dataclass field with its description and, for a number, its inclusive range.

    A list or tuple default is copied for every instance (lists need a factory).
    """
    metadata = {DESCRIPTION: description, RANGE: range}
    if isinstance(default, list):
        frozen = tuple(default)
        return dataclasses.field(default_factory=lambda: list(frozen), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)

