"""The policy runner's bookkeeping, without ROS: input buffers, the query rule, events.

- Inputs are kept by stamp (a few of each). An observation is anchored at the newest camera
  image (policies with an image) or the newest joint state; the other inputs are the ones
  nearest to that stamp, within ``sync_tolerance_s``.
- A query is due when no query is out, the anchor is at or after the end of the chunk sent
  last (the arm has executed it) and the anchor is newer than the last observation queried;
  after a refused chunk the same observation may be tried again after ``retry_s``.
- Every decision is a :class:`RunnerEvent` (sent, refused, hold, stop), published on the
  runner's DiagnosticArray.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

T = TypeVar('T')
EventKind = Literal['sent', 'refused', 'hold', 'stop']


@dataclass(frozen=True)
class RunnerEvent:
    """One decision of the runner, with the stamp of the observation it concerns."""

    kind: EventKind
    reason: str = ''
    detail: str = ''
    stamp_ns: int = 0
    values: dict[str, float | str] = field(default_factory=dict)


class StampBuffer(Generic[T]):
    """The last ``size`` values of one input, by stamp (newest last)."""

    def __init__(self, size: int = 16) -> None:
        self._items: deque[tuple[int, T]] = deque(maxlen=size)

    def add(self, stamp_ns: int, value: T) -> None:
        """Keep a value (an older stamp than the newest replaces nothing and is dropped)."""
        if self._items and stamp_ns < self._items[-1][0]:
            return
        if self._items and stamp_ns == self._items[-1][0]:
            self._items.pop()
        self._items.append((stamp_ns, value))

    @property
    def newest_stamp(self) -> int | None:
        """The newest stamp (None while empty)."""
        return self._items[-1][0] if self._items else None

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> T | None:
        """The value nearest to ``stamp_ns`` if within ``tolerance_ns``, else None."""
        best: tuple[int, T] | None = None
        for item in self._items:
            if best is None or abs(item[0] - stamp_ns) < abs(best[0] - stamp_ns):
                best = item
        if best is None or abs(best[0] - stamp_ns) > tolerance_ns:
            return None
        return best[1]

    def clear(self) -> None:
        """Forget every value."""
        self._items.clear()


@dataclass
class QueryClock:
    """When the runner may query (module docstring); stamps in ns, ``now_s`` monotonic."""

    retry_s: float = 0.5
    in_flight: bool = False
    chunk_end_ns: int | None = None
    last_anchor_ns: int = -1
    retry_at_s: float | None = None

    def due(self, anchor_ns: int, now_s: float) -> bool:
        """Whether an observation anchored at ``anchor_ns`` should be queried now."""
        if self.in_flight:
            return False
        if self.chunk_end_ns is not None and anchor_ns < self.chunk_end_ns:
            return False
        if anchor_ns > self.last_anchor_ns:
            return True
        return self.retry_at_s is not None and now_s >= self.retry_at_s

    def queried(self, anchor_ns: int) -> None:
        """A query from the observation at ``anchor_ns`` went out."""
        self.in_flight = True
        self.last_anchor_ns = anchor_ns
        self.retry_at_s = None

    def sent(self, start_ns: int, duration_s: float) -> None:
        """Its chunk was sent at ``start_ns`` and takes ``duration_s``."""
        self.in_flight = False
        self.chunk_end_ns = start_ns + round(duration_s * 1e9)

    def refused(self, now_s: float) -> None:
        """Its chunk was refused (or the query failed): the arm holds."""
        self.in_flight = False
        self.retry_at_s = now_s + self.retry_s

    def executing(self, now_ns: int) -> bool:
        """Whether a sent chunk is still being executed at ``now_ns``."""
        return self.chunk_end_ns is not None and now_ns < self.chunk_end_ns

    def stopped(self) -> None:
        """The chunk being executed was stopped: the next fresh observation may query."""
        self.chunk_end_ns = None
