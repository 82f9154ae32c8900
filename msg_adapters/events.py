"""Episode events and the other JSON schemas (docs/topics.md) ↔ std_msgs/String."""

from __future__ import annotations

import json
from typing import Any

from std_msgs.msg import String

from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.msg_adapters.errors import AdapterError


def event_to_msg(event: EpisodeEvent) -> String:
    """A String holding the event as compact JSON."""
    return String(data=event.to_json())


def event_from_msg(msg: String) -> EpisodeEvent:
    """The EpisodeEvent of a String (raises EventError naming the offending field)."""
    return EpisodeEvent.from_json(msg.data)


def json_to_msg(obj: Any) -> String:
    """A String of any JSON-serialisable value (compact; NaN and infinity rejected)."""
    try:
        return String(data=json.dumps(obj, separators=(',', ':'), allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise AdapterError(f'value cannot travel as JSON: {exc}') from exc


def json_from_msg(msg: String) -> Any:
    """The value a String holds as JSON."""
    try:
        return json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise AdapterError(f'message is not JSON ({exc}): {msg.data[:80]!r}') from exc
