"""Which device names the bridge serves, and what it keeps of each across its sessions.

Every device name the bridge serves costs it ROS entities (publishers, subscriptions, one
publisher per extras name), so the names are bounded: an optional allow-list, a cap on the
names with live or recent state, extras names capped per device (not per session), and
the entities of a device idle for a while destroyed (docs/security.md). Pure bookkeeping
owned by the server's loop; the node creates and destroys the entities.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

from robopocket_ros.bridge.errors import DeviceRefusedError
from robopocket_ros.protocol import errors as codes


@dataclass
class DeviceState:
    """What outlives one session of a device: its extras names (each one is a topic)."""

    name: str
    extras: set[str] = field(default_factory=set)
    live: bool = False
    ended_ns: int = 0
    """When its last session ended (meaningful while not live)."""


class DeviceBook:
    """The device names with live or recent state (at most ``max_devices``)."""

    def __init__(self, max_devices: int, allowed: Collection[str] = (),
                 idle_ns: int = 300_000_000_000) -> None:
        self.max_devices = max_devices
        self.allowed = frozenset(allowed)
        self.idle_ns = idle_ns
        self._devices: dict[str, DeviceState] = {}
        self.recording_room: int | None = None
        """How many more devices the dataset writer can record (its ``/dataset/status``;
        None: not heard). At 0 a new device name is refused: it would go unrecorded."""

    def __len__(self) -> int:
        return len(self._devices)

    def __contains__(self, device: object) -> bool:
        return device in self._devices

    def admit(self, device: str) -> DeviceState:
        """The state of ``device`` for a new session (marked live); raises
        :class:`DeviceRefusedError` for a name off the allow-list or one beyond the cap."""
        if self.allowed and device not in self.allowed:
            raise DeviceRefusedError(
                codes.CLOSE_DEVICE_NOT_ALLOWED,
                f"device {device!r} is not in this bridge's devices list")
        state = self._devices.get(device)
        if state is None:
            if len(self._devices) >= self.max_devices:
                raise DeviceRefusedError(
                    codes.CLOSE_TOO_MANY_DEVICES,
                    f'this bridge serves at most {self.max_devices} devices at a time: try '
                    'again later')
            if self.recording_room is not None and self.recording_room <= 0:
                raise DeviceRefusedError(
                    codes.CLOSE_TOO_MANY_DEVICES,
                    'the dataset writer has no room for another device (its max_topics): '
                    'try again later, or reuse a known name')
            state = self._devices[device] = DeviceState(device)
        state.live = True
        return state

    def ended(self, device: str, now_ns: int) -> None:
        """The session of ``device`` is over: its idle time starts."""
        state = self._devices.get(device)
        if state is not None:
            state.live, state.ended_ns = False, now_ns

    def expire(self, now_ns: int) -> list[str]:
        """Forget the devices idle for ``idle_ns`` and return their names (their entities
        are to be destroyed)."""
        gone = [name for name, s in self._devices.items()
                if not s.live and now_ns - s.ended_ns >= self.idle_ns]
        for name in gone:
            del self._devices[name]
        return gone
