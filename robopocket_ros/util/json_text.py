"""JSON objects carried as text (std_msgs/String payloads, metadata fields)."""

from __future__ import annotations

import json
from typing import Any

from robopocket_ros.domain.errors import RobopocketError


def parse_object(text: str, what: str, error: type[RobopocketError]) -> dict[str, Any]:
    """``text`` parsed as a JSON object; raises ``error`` saying that ``what`` is not JSON or
    not an object."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f'{what} is not JSON: {exc}') from exc
    if not isinstance(obj, dict):
        raise error(f'{what} must be a JSON object, got {type(obj).__name__}')
    return obj
