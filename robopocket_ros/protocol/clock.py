"""Clock-offset estimation from ping/pong round trips (NTP-style, docs/phone-protocol.md).

Each round trip gives the server's send and receive times ``t0``, ``t3`` and the phone's
receive and send times ``t1``, ``t2``. With one-way delays ``up, down ≥ 0`` the phone's
offset (phone clock − server clock) ``θ`` satisfies

    θ = o − (up − down) / 2,   o = ((t1 − t0) + (t2 − t3)) / 2,   delay d = up + down,

so every sample bounds ``θ`` to the interval ``[o − d/2, o + d/2]``. The estimate is the
midpoint of the region covered by the most intervals of a sliding window (Marzullo's
algorithm): the minimum-delay samples are the narrowest intervals and decide it, and a few
inconsistent samples (a clock step, a stalled process) are outvoted. Slow drift (the two
crystals run at different rates) is followed by a two-point line through the
lowest-delay samples once the window spans long enough: the offsets at the centres of the
two halves of the window give its slope. The intervals are de-trended with it before they
are intersected. Only the narrowest intervals take part (they decide the answer anyway).
The reported bound is honest and owes nothing to the fit: each interval widened by
``max_drift`` times its age holds the offset now whatever the drift (up to ``max_drift``),
so the offset lies within the estimate ± the distance to the far end of their intersection.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.protocol.errors import INTERNAL, ClockError, ProtocolError

FloatArray = npt.NDArray[np.float64]

DRIFT_PASSES = 4
"""Drift passes: each de-trends the window with the slope found so far (it converges)."""


@dataclass(frozen=True)
class ClockSample:
    """One round trip: server send/receive times and phone receive/send times (ns)."""

    server_tx_ns: int
    client_rx_ns: int
    client_tx_ns: int
    server_rx_ns: int

    @property
    def delay_ns(self) -> int:
        """Round-trip network delay, the phone's processing time excluded."""
        return (self.server_rx_ns - self.server_tx_ns) - (self.client_tx_ns - self.client_rx_ns)

    @property
    def offset_ns(self) -> float:
        """Raw offset (phone − server) of this sample; wrong by at most ``delay_ns / 2``."""
        return ((self.client_rx_ns - self.server_tx_ns)
                + (self.client_tx_ns - self.server_rx_ns)) / 2.0


@dataclass(frozen=True)
class ClockEstimate:
    """``offset(t) = offset_ns + drift · (t − ref_ns)``, t in server nanoseconds."""

    offset_ns: float
    drift: float          # dimensionless (ns of offset per ns of server time)
    ref_ns: int
    samples: int
    bound_ns: float       # the true offset lies within offset_ns ± bound_ns

    def offset_at(self, server_ns: int) -> float:
        """The phone's clock offset at a server time."""
        return self.offset_ns + self.drift * (server_ns - self.ref_ns)


class ClockEstimator:
    """Sliding-window offset + drift estimate of one phone's clock against the server's."""

    def __init__(self, window_s: float = 20.0, max_samples: int = 1024,
                 drift_min_span_s: float = 8.0, narrowest: int = 64,
                 max_drift: float = 500e-6) -> None:
        if window_s <= 0 or max_samples < 1 or narrowest < 1:
            raise ProtocolError(INTERNAL, 'clock window must be positive and hold at least one '
                                'sample')
        self._window_ns = int(window_s * 1e9)
        self._drift_min_span_ns = int(drift_min_span_s * 1e9)
        self._narrowest = narrowest
        self._max_drift = max_drift
        self._samples: deque[ClockSample] = deque(maxlen=max_samples)
        self._estimate: ClockEstimate | None = None
        self._latest_ns = -(2**63)

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def estimate(self) -> ClockEstimate | None:
        """The current estimate, or None before the first sample."""
        return self._estimate

    def add(self, sample: ClockSample) -> ClockEstimate:
        """Take one round trip into the window and re-estimate; raises ClockError if bogus.

        Pongs may arrive out of order (a jittery link): samples need not be sorted.
        """
        if sample.server_rx_ns < sample.server_tx_ns:
            raise ClockError('pong received before its ping was sent (server clock went back)')
        if sample.client_tx_ns < sample.client_rx_ns:
            raise ClockError(
                f'client_tx_ns {sample.client_tx_ns} is before client_rx_ns '
                f'{sample.client_rx_ns}: the phone must stamp receive first, then send')
        if sample.delay_ns < 0:
            raise ClockError(
                f'round trip has negative delay ({sample.delay_ns} ns): the phone spent longer '
                'between receive and send than the whole round trip took')
        self._samples.append(sample)
        self._latest_ns = max(self._latest_ns, sample.server_rx_ns)
        horizon = self._latest_ns - self._window_ns
        while self._samples[0].server_rx_ns < horizon:
            self._samples.popleft()
        self._estimate = self._fit(self._latest_ns)
        return self._estimate

    def to_server_ns(self, client_ns: int) -> int:
        """A phone stamp mapped into server time; raises ClockError before any sample."""
        est = self._estimate
        if est is None:
            raise ClockError('no clock sample yet: the phone has not answered a ping')
        approx = client_ns - est.offset_ns
        return round(client_ns - est.offset_at(int(approx)))

    def _fit(self, ref_ns: int) -> ClockEstimate:
        raw = np.array([(s.server_rx_ns - ref_ns, s.offset_ns, s.delay_ns)
                        for s in self._samples], dtype=np.float64)
        t, offset, delay = raw[:, 0], raw[:, 1], raw[:, 2]
        drift = 0.0
        if t.max() - t.min() >= self._drift_min_span_ns and len(t) >= 16:
            # Offset at the centre of each half of the window; their slope is the drift.
            # Each further pass de-trends the halves with the slope found so far.
            split = (t.min() + t.max()) / 2.0
            first, second = t < split, t >= split
            centres = float(t[first].mean()), float(t[second].mean())
            for _ in range(DRIFT_PASSES):
                est = offset - drift * t
                a = self._midpoint(est[first], delay[first])
                b = self._midpoint(est[second], delay[second])
                drift += (b - a) / (centres[1] - centres[0])
                drift = max(-self._max_drift, min(self._max_drift, drift))
        estimate = self._midpoint(offset - drift * t, delay)
        # The bound assumes nothing of the fit: with any drift up to max_drift, an interval
        # of age |t| (t ≤ 0: the reference is the newest sample) widened by max_drift·|t|
        # holds the offset now, so their intersection does.
        low, high = self._bounds(offset, delay + 2.0 * self._max_drift * np.abs(t))
        return ClockEstimate(offset_ns=estimate, drift=drift, ref_ns=ref_ns, samples=len(t),
                             bound_ns=max(high - estimate, estimate - low))

    def _midpoint(self, centre: FloatArray, delay: FloatArray) -> float:
        low, high = self._bounds(centre, delay)
        return (low + high) / 2.0

    def _bounds(self, centre: FloatArray, delay: FloatArray) -> tuple[float, float]:
        if len(delay) > self._narrowest:
            keep = np.argpartition(delay, self._narrowest - 1)[:self._narrowest]
            centre, delay = centre[keep], delay[keep]
        return marzullo(centre - delay / 2.0, centre + delay / 2.0)


def marzullo(lows: FloatArray, highs: FloatArray) -> tuple[float, float]:
    """The interval covered by the most of the intervals ``[lows[i], highs[i]]``.

    Ties go to the lowest such interval. Touching intervals count as overlapping.
    """
    values = np.concatenate([lows, highs])
    # Starts sort before ends at equal values, so touching intervals overlap.
    kinds = np.concatenate([np.zeros(len(lows)), np.ones(len(highs))])
    order = np.lexsort((kinds, values))
    steps = np.where(kinds[order] == 0.0, 1, -1)
    coverage = np.cumsum(steps)
    best = int(np.argmax(coverage))
    return float(values[order][best]), float(values[order][best + 1])
