"""The episodes panel: takes per user and kind, per hour, and the latest answers."""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import asdict, dataclass
from typing import Any

from robopocket_ros.domain.events import EpisodeEvent

HOUR_NS = 3600 * 10**9
HOURS_KEPT = 48
RECENT = 20
MAX_TAKES = 10_000
"""Takes whose user and kind are remembered (for their acks), oldest forgotten first."""
MAX_ROWS = 1000
"""(user, kind) rows at most; takes of further users count under user '…'."""


@dataclass
class UserKindRow:
    """The takes of one user of one kind."""

    user: str
    kind: str
    saved: int = 0
    incomplete: int = 0
    discarded: int = 0
    rejected: int = 0
    frames: int = 0
    invalid_frames: int = 0


class EpisodeTally:
    """Counts takes from the bridge's episode events, the writer's acks and its
    announcements (a save is counted once, from its announcement)."""

    def __init__(self) -> None:
        self._takes: OrderedDict[tuple[str, str], tuple[str, str]] = OrderedDict()
        """(device, phone episode id) → (user, kind), from the start events."""
        self._rows: dict[tuple[str, str], UserKindRow] = {}
        self._hours: dict[int, dict[str, int]] = {}
        self._recent: deque[dict[str, Any]] = deque(maxlen=RECENT)

    def event(self, event: EpisodeEvent) -> None:
        """An episode event the bridge published (its start names user and kind)."""
        if event.action == 'start':
            self._takes[(event.device, event.episode)] = (event.user, event.kind)
            while len(self._takes) > MAX_TAKES:
                self._takes.popitem(last=False)

    def ack(self, device: str, payload: dict[str, Any], user: str, now_ns: int) -> None:
        """The writer's ``episode_ack`` for a device (``user``: its phone's, as fallback)."""
        episode = str(payload.get('episode', ''))
        status = str(payload.get('status', ''))
        take_user, kind = self._takes.get((device, episode), (user, 'demo'))
        self._recent.appendleft({
            't_ns': now_ns, 'device': device, 'user': take_user, 'episode': episode,
            'action': str(payload.get('action', '')), 'status': status,
            'frames': int(payload.get('frames', 0) or 0),
            'invalid_frames': int(payload.get('invalid_frames', 0) or 0),
            'reason': str(payload.get('reason', ''))[:200]})
        row = self._row(take_user, kind)
        if status == 'discarded':
            row.discarded += 1
        elif status == 'rejected' and payload.get('action') == 'start':
            row.rejected += 1        # (a rejected stop or abort is of a take never started)
        else:
            return
        self._hour(now_ns)[status] += 1

    def saved(self, announcement: dict[str, Any], now_ns: int) -> None:
        """A ``/dataset/episodes`` announcement: one finished episode."""
        row = self._row(str(announcement.get('user', '')), str(announcement.get('kind', 'demo')))
        if announcement.get('status') == 'complete':
            row.saved += 1
        else:
            row.incomplete += 1
        row.frames += int(announcement.get('frames', 0) or 0)
        row.invalid_frames += int(announcement.get('invalid_frames', 0) or 0)
        self._hour(now_ns)['saved'] += 1

    def panel(self) -> dict[str, Any]:
        """The episodes part of the snapshot."""
        return {
            'by_user': [asdict(r) for r in sorted(self._rows.values(),
                                                  key=lambda r: (r.user, r.kind))],
            'per_hour': [{'hour_ns': h, **c} for h, c in sorted(self._hours.items())],
            'recent': list(self._recent)}

    def _row(self, user: str, kind: str) -> UserKindRow:
        key = (user, kind)
        if key not in self._rows and len(self._rows) >= MAX_ROWS:
            key = ('…', kind)
        if key not in self._rows:
            self._rows[key] = UserKindRow(*key)
        return self._rows[key]

    def _hour(self, now_ns: int) -> dict[str, int]:
        hour = now_ns - now_ns % HOUR_NS
        if hour not in self._hours:
            self._hours[hour] = {'saved': 0, 'discarded': 0, 'rejected': 0}
            for old in sorted(self._hours)[:-HOURS_KEPT]:
                del self._hours[old]
        return self._hours[hour]
