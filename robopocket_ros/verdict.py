"""Per-frame check results (tracking quality, kinematic feasibility) and episode summaries."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum


class Level(IntEnum):
    """Severity, numerically equal to diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class Verdict:
    """The verdict on one frame of one device."""

    device: str
    seq: int
    stamp_ns: int
    valid: bool
    level: Level
    reasons: tuple[str, ...] = ()
    metrics: Mapping[str, float] = field(default_factory=dict)
    joints: tuple[float, ...] | None = None


@dataclass
class EpisodeSummary:
    """Valid and invalid frame counts, per reason, over an episode."""

    frames: int = 0
    invalid_frames: int = 0
    reasons: Counter[str] = field(default_factory=Counter)

    def add(self, verdict: Verdict) -> None:
        """Count one frame's verdict."""
        self.frames += 1
        if not verdict.valid:
            self.invalid_frames += 1
        self.reasons.update(verdict.reasons)

    @classmethod
    def of(cls, verdicts: Iterable[Verdict]) -> EpisodeSummary:
        """The summary of a sequence of verdicts."""
        summary = cls()
        for verdict in verdicts:
            summary.add(verdict)
        return summary

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form, as stored in episode metadata."""
        return {'frames': self.frames, 'invalid_frames': self.invalid_frames,
                'reasons': dict(sorted(self.reasons.items()))}
