"""The dataset writer's queues: one per device, served round-robin, bounded in memory.

DDS callbacks put each device's messages on that device's queue; the one disk thread takes
one message of each device in turn, so a flood from one device delays another device's
messages (and its acks) by at most one message per busy device. A device may hold at most
``max_per_device`` messages, and all queues together at most ``max_bytes``: past that the
newest message of a device over its own bound is dropped, else the oldest of the device
holding the most bytes (the flooder pays). Every drop is reported to the consumer with the
device's next item as a :class:`Lost`, so the recorder can mark the episode incomplete.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

from robopocket_ros.dataset.recording.recorder import Incoming


@dataclass
class Lost:
    """Messages of one device dropped since it was last served."""

    count: int = 0
    last_pub_ns: int = 0
    event: bool = False       # an episode event was among them


@dataclass(frozen=True)
class Item:
    """A message to record (``event``: it is the device's episode event)."""

    msg: Incoming
    event: bool


@dataclass(frozen=True)
class Forget:
    """Drop the state of an idle device (sent after its subscriptions are gone)."""


@dataclass
class Served:
    """What the disk thread handles next for one device."""

    device: str
    lost: Lost | None
    entry: Item | Forget | None


@dataclass
class _Device:
    entries: deque[Item | Forget] = field(default_factory=deque)
    nbytes: int = 0
    lost: Lost | None = None


class DeviceQueues:
    """Per-device FIFO queues with a fair, blocking :meth:`get` (thread-safe)."""

    def __init__(self, max_per_device: int, max_bytes: int) -> None:
        self.max_per_device = max_per_device
        self.max_bytes = max_bytes
        self.dropped = 0
        """Messages dropped so far (all devices)."""
        self._devices: dict[str, _Device] = {}
        self._ready: deque[str] = deque()     # devices with something to serve, in turn
        self._nbytes = 0
        self._closed = False
        self._cond = threading.Condition()

    def put(self, msg: Incoming, event: bool) -> bool:
        """Queue a message; returns False if a message (this or another) was dropped."""
        size = len(msg.data)
        with self._cond:
            dev = self._device(msg.device)
            dropped = False
            if len(dev.entries) >= self.max_per_device:
                self._drop(dev, msg, event)
                return False
            while self._nbytes + size > self.max_bytes and self._nbytes:
                victim = max(self._devices.values(), key=lambda d: d.nbytes)
                if victim is dev and not dev.entries:
                    break
                self._evict(victim)
                dropped = True
            dev.entries.append(Item(msg, event))
            dev.nbytes += size
            self._nbytes += size
            self._cond.notify()
            return not dropped

    def forget(self, device: str) -> None:
        """Queue a :class:`Forget` for ``device`` behind its messages."""
        with self._cond:
            self._device(device).entries.append(Forget())
            self._cond.notify()

    def get(self, timeout: float) -> Served | None:
        """The next device's next entry, waiting up to ``timeout`` s; a Served with no
        entry on timeout; None once closed and empty."""
        with self._cond:
            if not self._ready and not self._closed:
                self._cond.wait(timeout)
            if not self._ready:
                return None if self._closed else Served('', None, None)
            device = self._ready.popleft()
            dev = self._devices[device]
            lost, dev.lost = dev.lost, None
            entry = dev.entries.popleft() if dev.entries else None
            if isinstance(entry, Item):
                dev.nbytes -= len(entry.msg.data)
                self._nbytes -= len(entry.msg.data)
            if dev.entries or dev.lost:
                self._ready.append(device)
            else:
                del self._devices[device]
            return Served(device, lost, entry)

    def queued(self) -> frozenset[str]:
        """Devices with messages waiting."""
        with self._cond:
            return frozenset(self._devices)

    def close(self) -> None:
        """Let :meth:`get` return None once everything queued was served."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _device(self, device: str) -> _Device:
        dev = self._devices.get(device)
        if dev is None:
            dev = self._devices[device] = _Device()
            self._ready.append(device)
        return dev

    def _drop(self, dev: _Device, msg: Incoming, event: bool) -> None:
        lost = dev.lost = dev.lost or Lost()
        lost.count += 1
        lost.last_pub_ns = max(lost.last_pub_ns, msg.pub_ns)
        lost.event = lost.event or event
        self.dropped += 1

    def _evict(self, dev: _Device) -> None:
        for i, entry in enumerate(dev.entries):
            if isinstance(entry, Item):
                del dev.entries[i]
                dev.nbytes -= len(entry.msg.data)
                self._nbytes -= len(entry.msg.data)
                self._drop(dev, entry.msg, entry.event)
                return
