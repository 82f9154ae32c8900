"""Who a device is: the JSON latched on ``/<device>/session`` (docs/topics.md, *SessionMeta*).

The bridge latches it at every hello (a later hello that changes it latches the new one),
bag_replay for the devices of the episode it plays. Other nodes learn from it before any
take which rig and arm a phone is (the inference node's rig query, docs/policy.md).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from robopocket_ros.domain.events import ARMS, Arm
from robopocket_ros.util.json_text import parse_object
from robopocket_ros.wire.errors import WireError


@dataclass(frozen=True)
class SessionMeta:
    """A device's hello as other nodes see it: its rig and arm, and its user."""

    device: str
    rig: str = ''
    arm: Arm = 'single'
    user: str = ''

    @property
    def rig_arm(self) -> bool:
        """Whether the device is one arm of a two-arm rig."""
        return bool(self.rig) and self.arm != 'single'

    def to_json(self) -> str:
        """Compact JSON for a std_msgs/String."""
        return json.dumps(asdict(self), separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> SessionMeta:
        """Parse and check it (unknown keys are ignored); raises WireError naming the
        offending field."""
        raw = parse_object(text, 'session meta', WireError)
        for key in ('device', 'rig', 'user'):
            if not isinstance(raw.get(key, ''), str):
                raise WireError(f'session meta {key} must be a string, got {raw[key]!r}')
        if 'device' not in raw:
            raise WireError("session meta lacks 'device'")
        arm = raw.get('arm', 'single')
        if arm not in ARMS:
            raise WireError(f'session meta arm {arm!r} not in {ARMS}')
        return cls(raw['device'], raw.get('rig', ''), arm, raw.get('user', ''))
