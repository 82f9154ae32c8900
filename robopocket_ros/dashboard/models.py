"""The models and inference panels: versions served, the trainer's progress, how long a
correction takes to come back as foresight, and foresight latency."""

from __future__ import annotations

from collections import Counter, deque
from typing import Any

import numpy as np

HISTORY = 20
LOSS_POINTS = 500
LATENCIES = 1000
"""Foresight latencies (and batch sizes) kept for the histogram and percentiles."""
HIST_BINS = 20
MAX_CORRECTIONS = 1000


class ModelTrack:
    """Model versions, trainer status and the correction → foresight loop."""

    def __init__(self) -> None:
        self.current: str | None = None
        self.since_ns: int | None = None
        self._history: deque[dict[str, Any]] = deque(maxlen=HISTORY)
        self._trainer: dict[str, Any] | None = None
        self._loss: deque[tuple[int, float]] = deque(maxlen=LOSS_POINTS)
        self._published: list[tuple[int, str]] = []
        """(trainer step, version) of every model the trainer published, in order."""
        self._first_foresight: dict[str, int] = {}
        self._corrections: dict[str, int] = {}
        """Correction episode id → when it was announced."""

    def model(self, version: str | None, now_ns: int) -> None:
        """The inference node switched to ``version``."""
        if version != self.current or self.since_ns is None:
            self.current, self.since_ns = version, now_ns
            self._history.append({'version': version, 't_ns': now_ns})

    def trainer(self, status: dict[str, Any]) -> None:
        """A ``/trainer/status`` message (a loss that is not a finite number counts as
        none: the snapshot is strict JSON)."""
        step, loss, version = status.get('step'), status.get('loss'), status.get('version')
        if not _finite(loss):
            status, loss = {**status, 'loss': None}, None
        self._trainer = status
        if isinstance(step, int) and isinstance(loss, int | float):
            if not self._loss or self._loss[-1][0] != step:
                self._loss.append((step, float(loss)))
        if isinstance(version, str) and isinstance(step, int) and (
                not self._published or self._published[-1][1] != version):
            self._published.append((step, version))

    def correction(self, episode_id: str, now_ns: int) -> None:
        """A correction episode was announced."""
        if len(self._corrections) < MAX_CORRECTIONS:
            self._corrections.setdefault(episode_id, now_ns)

    def foresight(self, version: str | None, now_ns: int) -> None:
        """A foresight from ``version`` reached a phone."""
        if version is not None and len(self._first_foresight) < MAX_CORRECTIONS:
            self._first_foresight.setdefault(version, now_ns)

    def panel(self) -> dict[str, Any]:
        """The models part of the snapshot."""
        trainer = self._trainer
        return {
            'current': self.current, 'since_ns': self.since_ns,
            'history': list(self._history),
            'trainer': None if trainer is None else {
                key: trainer.get(key) for key in (
                    'state', 'step', 'loss', 'version', 'published', 'demos',
                    'corrections', 'picked_up', 'drawn')},
            'loss_curve': [[s, v] for s, v in self._loss],
            'correction_to_foresight_s': self._loop_times()}

    def _loop_times(self) -> list[dict[str, Any]]:
        """Per correction: announcement → the first foresight of the first model published
        after the trainer picked it up."""
        picked = (self._trainer or {}).get('picked_up') or {}
        out = []
        for episode, announced in self._corrections.items():
            step = picked.get(episode)
            if not isinstance(step, int):
                continue
            version = next((v for s, v in self._published if s > step), None)
            shown = self._first_foresight.get(version) if version else None
            if shown is not None:
                out.append({'episode': episode, 'seconds': round((shown - announced) / 1e9, 2)})
        return out


class InferenceStats:
    """Foresight latency, batch sizes and queue depth as the bridge relays them."""

    def __init__(self) -> None:
        self.queries = 0
        self._latency: deque[float] = deque(maxlen=LATENCIES)
        self._batches: deque[int] = deque(maxlen=LATENCIES)
        self._queue: int | None = None

    def foresight(self, latency_ms: float, extra: dict[str, Any]) -> None:
        """One foresight's metadata."""
        self.queries += 1
        if _finite(latency_ms):
            self._latency.append(float(latency_ms))
        batch, queue = extra.get('batch'), extra.get('queue')
        if isinstance(batch, int):
            self._batches.append(batch)
        if isinstance(queue, int):
            self._queue = queue

    def panel(self) -> dict[str, Any]:
        """The inference part of the snapshot."""
        lat = np.asarray(self._latency, dtype=float)
        if lat.size:
            counts, edges = np.histogram(lat, bins=HIST_BINS, range=(0.0, float(lat.max()) or 1.0))
            p50, p95 = (round(float(np.percentile(lat, q)), 2) for q in (50, 95))
        else:
            counts, edges, p50, p95 = np.zeros(0, int), np.zeros(0), None, None
        return {
            'queries': self.queries, 'latency_p50_ms': p50, 'latency_p95_ms': p95,
            'latency_hist': {'edges_ms': [round(float(e), 2) for e in edges],
                             'counts': [int(c) for c in counts]},
            'batch_sizes': {str(k): n for k, n in sorted(Counter(self._batches).items())},
            'queue_last': self._queue}


def _finite(value: object) -> bool:
    """Whether ``value`` is a finite int or float (not a bool)."""
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and bool(np.isfinite(value)))
