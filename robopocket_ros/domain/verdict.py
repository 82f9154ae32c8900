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


@dataclass(frozen=True)
class CheckResult:
    """One group of checks on one frame (tracking, kinematics): a part of a Verdict.

    A frame is invalid when any part is at ERROR level; WARN parts keep it valid.
    """

    level: Level = Level.OK
    reasons: tuple[str, ...] = ()
    metrics: Mapping[str, float] = field(default_factory=dict)

    @property
    def valid(self) -> bool:
        """True unless the level is ERROR or worse."""
        return self.level < Level.ERROR


def combine_checks(device: str, seq: int, stamp_ns: int, parts: Iterable[CheckResult],
                   joints: tuple[float, ...] | None = None) -> Verdict:
    """The verdict of a frame from its check parts: worst level, all reasons and metrics."""
    level = Level.OK
    reasons: list[str] = []
    metrics: dict[str, float] = {}
    for part in parts:
        level = max(level, part.level)
        reasons.extend(r for r in part.reasons if r not in reasons)
        metrics.update(part.metrics)
    return Verdict(device=device, seq=seq, stamp_ns=stamp_ns, valid=level < Level.ERROR,
                   level=level, reasons=tuple(reasons), metrics=metrics, joints=joints)


def add_check(verdict: Verdict, part: CheckResult) -> Verdict:
    """The verdict with one more check part (a check that needs the frame's verdict, such
    as the one between a rig's two arms)."""
    own = CheckResult(verdict.level, verdict.reasons, verdict.metrics)
    return combine_checks(verdict.device, verdict.seq, verdict.stamp_ns, (own, part),
                          verdict.joints)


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
