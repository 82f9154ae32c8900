"""Per-session rules that a single message cannot show: order of seq and stamps, rates."""

from __future__ import annotations

from robopocket_ros.protocol.errors import INTERNAL, RATE_LIMITED, STALE_FRAME, ProtocolError
from robopocket_ros.protocol.messages import Frame


class FrameOrder:
    """Checks that frame ``seq`` strictly increases and ``stamp_ns`` never goes back.

    A rejected frame does not move the state, so the next good frame is accepted.
    """

    def __init__(self) -> None:
        self.last_seq: int | None = None
        self.last_stamp_ns: int | None = None

    def check(self, frame: Frame) -> None:
        """Accept the frame or raise ``stale_frame``."""
        if self.last_seq is not None and frame.seq <= self.last_seq:
            raise ProtocolError(STALE_FRAME, f'frame seq {frame.seq} is not above the last '
                                f'accepted seq {self.last_seq}', frame.seq)
        if self.last_stamp_ns is not None and frame.stamp_ns < self.last_stamp_ns:
            raise ProtocolError(STALE_FRAME, f'frame stamp_ns {frame.stamp_ns} is before the '
                                f'last accepted stamp {self.last_stamp_ns}', frame.seq)
        self.last_seq = frame.seq
        self.last_stamp_ns = frame.stamp_ns


class TokenBucket:
    """Rate limit: ``rate`` events per second on average, bursts of up to ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        if rate <= 0 or burst < 1:
            raise ProtocolError(INTERNAL, f'rate {rate} must be positive and burst {burst} '
                                'at least 1')
        self.rate = rate
        self.burst = burst
        self._tokens = burst
        self._last_ns: int | None = None

    def tokens(self, now_ns: int) -> float:
        """The tokens there are at ``now_ns`` (refilled by the time since the last call)."""
        if self._last_ns is not None:
            elapsed = max(0, now_ns - self._last_ns) / 1e9
            self._tokens = min(self.burst, self._tokens + elapsed * self.rate)
        self._last_ns = now_ns
        return self._tokens

    def take(self, now_ns: int) -> bool:
        """Spend one token if there is one."""
        if self.tokens(now_ns) >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def check(self, now_ns: int, what: str, seq: int | None = None) -> None:
        """Spend a token or raise ``rate_limited``."""
        if not self.take(now_ns):
            raise ProtocolError(RATE_LIMITED, f'{what} over {self.rate:g}/s: dropped', seq)
