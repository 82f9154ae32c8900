"""What an unauthenticated peer may cost the bridge: connections waiting for their hello,
bad-token guesses, and log lines about refusals (docs/security.md).

Pure bookkeeping, no network code: the server asks the gate before it reads a hello and
before it compares a token, and tells the refusal log about every connection it closes.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, OrderedDict

from robopocket_ros.protocol import TokenBucket

MAX_UNAUTHENTICATED = 64
"""Connections waiting for their hello, all addresses together; more are closed at once."""
MAX_UNAUTHENTICATED_PER_IP = 8
"""Connections waiting for their hello from one address."""
RESERVED_FOR_KNOWN = 16
"""Waiting places beyond MAX_UNAUTHENTICATED that only known addresses may take: strangers
filling the pool cannot lock out the phones that were just working."""
KNOWN_FOR_S = 600.0
"""An address is known this long after a hello (or dashboard login) of it passed."""
BAD_TOKENS_PER_IP = (1.0, 5.0)
"""Bad tokens one address may send: rate per second, burst. Past it, that address's hellos
are refused at once, their token not compared."""
BAD_TOKENS_ALL = (10.0, 20.0)
"""Bad tokens from all addresses with one on record together: rate per second, burst (an
address with none on record is always heard once)."""
MAX_TRACKED_ADDRESSES = 4096
"""Addresses whose bad-token budget is remembered (the least recent is forgotten)."""
MAX_CLOSE_REASON = 120
"""Longest close reason sent (WebSocket allows 123 bytes)."""
REFUSALS_LOGGED_PER_PERIOD = 5
"""Refusals logged one by one per period; the rest are counted in one summary line."""
REFUSAL_LOG_PERIOD_S = 10.0


class HelloGate:
    """Budgets of connections that have not passed their hello, per address and in all."""

    def __init__(self, max_total: int = MAX_UNAUTHENTICATED,
                 max_per_address: int = MAX_UNAUTHENTICATED_PER_IP,
                 reserved: int = RESERVED_FOR_KNOWN, known_for_s: float = KNOWN_FOR_S) -> None:
        self.max_total = max_total
        self.max_per_address = max_per_address
        self.reserved = reserved
        self._known_for_ns = round(known_for_s * 1e9)
        self._waiting: Counter[str] = Counter()
        self._in_reserve = 0
        self._known: OrderedDict[str, int] = OrderedDict()    # address → last pass (ns)
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()
        self._all = TokenBucket(*BAD_TOKENS_ALL)

    @property
    def waiting(self) -> int:
        """Connections admitted and still waiting for their hello."""
        return sum(self._waiting.values())

    def admit(self, address: str, now_ns: int | None = None) -> Ticket | None:
        """A place for a new connection from ``address`` to send its hello in, held until
        the ticket is released; None when the budget is spent. An address known from a
        recent hello that passed may take a reserved place when the open ones are gone."""
        if self._waiting[address] >= self.max_per_address:
            return None
        reserve = False
        if self.waiting - self._in_reserve >= self.max_total:
            now = time.monotonic_ns() if now_ns is None else now_ns
            if not self.known(address, now) or self._in_reserve >= self.reserved:
                return None
            reserve = True
            self._in_reserve += 1
        self._waiting[address] += 1
        return Ticket(self, address, reserve)

    def _release(self, address: str, reserve: bool) -> None:
        self._waiting[address] -= 1
        if self._waiting[address] <= 0:
            del self._waiting[address]
        if reserve:
            self._in_reserve -= 1

    def passed(self, address: str, now_ns: int) -> None:
        """A hello (or dashboard login) of ``address`` passed: it is known for a while."""
        self._known.pop(address, None)
        self._known[address] = now_ns
        while len(self._known) > MAX_TRACKED_ADDRESSES:
            self._known.popitem(last=False)

    def known(self, address: str, now_ns: int) -> bool:
        """Whether a hello of ``address`` passed within the last ``known_for_s``."""
        seen = self._known.get(address)
        return seen is not None and now_ns - seen <= self._known_for_ns

    def may_try_token(self, address: str, now_ns: int) -> bool:
        """Whether a hello of ``address`` may have its token compared now: always for an
        address with no bad token on record (so strangers' guessing never locks out a phone
        with the right token), else within the address's budget and the budget of all
        such addresses together."""
        bucket = self._buckets.get(address)
        if bucket is None:
            return True
        return bucket.tokens(now_ns) >= 1.0 and self._all.tokens(now_ns) >= 1.0

    def bad_token(self, address: str, now_ns: int) -> None:
        """A hello of ``address`` had a bad token: it costs the address and the bridge one
        token each."""
        bucket = self._buckets.pop(address, None) or TokenBucket(*BAD_TOKENS_PER_IP)
        self._buckets[address] = bucket
        while len(self._buckets) > MAX_TRACKED_ADDRESSES:
            self._buckets.popitem(last=False)
        bucket.take(now_ns)
        self._all.take(now_ns)


class Ticket:
    """One connection's place in the :class:`HelloGate`."""

    def __init__(self, gate: HelloGate, address: str, reserve: bool = False) -> None:
        self._gate: HelloGate | None = gate
        self.address = address
        self.reserve = reserve
        """Whether it holds one of the places kept for known addresses."""

    def release(self) -> None:
        """Give the place back (the hello passed, failed, or the connection is gone); a
        second call does nothing."""
        if self._gate is not None:
            self._gate._release(self.address, self.reserve)
            self._gate = None


class RefusalLog:
    """Logs refused connections: the first few of each period one by one, then one summary
    line of what was refused (by close code), so a flood costs bounded log bytes."""

    def __init__(self, log: logging.Logger, per_period: int = REFUSALS_LOGGED_PER_PERIOD,
                 period_s: float = REFUSAL_LOG_PERIOD_S) -> None:
        self._log = log
        self._per_period = per_period
        self._period_ns = round(period_s * 1e9)
        self._start_ns = time.monotonic_ns()
        self._logged = 0
        self._suppressed: Counter[int] = Counter()

    def refused(self, address: str, code: int, reason: str) -> None:
        """A connection from ``address`` was closed with ``code`` (``reason`` is clipped)."""
        now = time.monotonic_ns()
        if now - self._start_ns >= self._period_ns:
            self.flush()
            self._start_ns, self._logged = now, 0
        if self._logged < self._per_period:
            self._logged += 1
            self._log.warning('refused %s: %d %s', address, code, reason)
        else:
            self._suppressed[code] += 1

    def flush(self) -> None:
        """Log the summary of the refusals not logged one by one (if any)."""
        if self._suppressed:
            counts = ', '.join(f'{n} × {code}' for code, n in sorted(self._suppressed.items()))
            self._log.warning('refused %d more connections (close code: %s)',
                              sum(self._suppressed.values()), counts)
            self._suppressed.clear()
