"""The devices panel: per phone, its session, rates, tracking, clock and recent validity."""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

from robopocket_ros.bridge.session import SessionInfo, SessionStats, SessionView

VALIDITY_WINDOW_NS = 10 * 10**9
"""The validity rate and top reasons cover this much of the recent past."""
MAX_VERDICTS = 4096
"""Verdicts kept per device (a 60 Hz phone fills the window with 600)."""
TOP_REASONS = 3


@dataclass
class DeviceRow:
    """What the board keeps of one device across its sessions."""

    device: str
    info: SessionInfo | None = None
    connected: bool = False
    stats: SessionStats = field(default_factory=SessionStats)
    recording: str | None = None
    frames_per_s: float = 0.0
    images_per_s: float = 0.0
    _rate_base: tuple[int, int, int] | None = None   # (t_ns, frames, images) of the last tick
    verdicts: deque[tuple[int, bool, tuple[str, ...]]] = field(
        default_factory=lambda: deque(maxlen=MAX_VERDICTS))
    model_version: str | None = None
    foresight_ns: int | None = None
    foresights: int = 0

    def update(self, view: SessionView | None, now_ns: int) -> None:
        """The device's session now (None: no live session); rates since the last tick."""
        if view is None:
            self.connected, self.recording = False, None
            self.frames_per_s = self.images_per_s = 0.0
            self._rate_base = None
            return
        if self.info is None or view.info.session != self.info.session:
            self._rate_base = None                     # a new session counts from zero
        self.info, self.stats, self.recording = view.info, view.stats, view.recording
        self.connected = True
        base = self._rate_base
        if base is not None and now_ns > base[0]:
            dt = (now_ns - base[0]) / 1e9
            self.frames_per_s = max(0.0, (view.stats.frames - base[1]) / dt)
            self.images_per_s = max(0.0, (view.stats.images - base[2]) / dt)
        self._rate_base = (now_ns, view.stats.frames, view.stats.images)

    def verdict(self, now_ns: int, valid: bool, reasons: tuple[str, ...]) -> None:
        """A validator verdict on one of its frames, heard at ``now_ns``."""
        self.verdicts.append((now_ns, valid, reasons))

    def row(self, now_ns: int) -> dict[str, Any]:
        """The device's row of the snapshot."""
        while self.verdicts and self.verdicts[0][0] < now_ns - VALIDITY_WINDOW_NS:
            self.verdicts.popleft()
        recent = list(self.verdicts)
        reasons = Counter(r for _, _, rs in recent for r in rs)
        info, stats = self.info, self.stats
        offset, bound = stats.clock_offset_ns, stats.clock_bound_ns
        return {
            'device': self.device,
            'user': info.user if info else '', 'rig': info.rig if info else '',
            'arm': info.arm if info else '', 'connected': self.connected,
            'connected_ns': info.connected_ns if info and self.connected else None,
            'frames': stats.frames, 'images': stats.images,
            'frames_per_s': round(self.frames_per_s, 2),
            'images_per_s': round(self.images_per_s, 2),
            'tracking': stats.tracking,
            'clock_offset_ms': None if offset is None else round(offset / 1e6, 3),
            'clock_uncertainty_ms': None if bound is None else round(bound / 1e6, 3),
            'valid_rate': (round(sum(v for _, v, _ in recent) / len(recent), 4)
                           if recent else None),
            'verdicts': len(recent),
            'top_reasons': [[r, n] for r, n in reasons.most_common(TOP_REASONS)],
            'model_version': self.model_version,
            'foresight_age_s': (None if self.foresight_ns is None
                                else round((now_ns - self.foresight_ns) / 1e9, 2)),
            'foresights': self.foresights,
            'recording': self.recording,
        }
