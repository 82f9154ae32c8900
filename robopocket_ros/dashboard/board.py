"""The fleet board: everything the dashboard shows, fed from any thread, one snapshot out.

The phone bridge node calls the ``on_*`` methods from its subscriptions and :meth:`tick`
once a period with the server's live sessions; :meth:`snapshot_json` is the last tick's
snapshot (docs/dashboard.md has its schema), which the server sends to every viewer.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

from robopocket_ros.bridge.session import SessionView
from robopocket_ros.dashboard.devices import DeviceRow
from robopocket_ros.dashboard.episodes import EpisodeTally
from robopocket_ros.dashboard.models import InferenceStats, ModelTrack
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.trajectory import ForesightMeta

__all__ = ['FleetBoard', 'SessionView']

LOG = logging.getLogger(__name__)

MAX_DEVICES = 4096
"""Device rows kept (the bridge's own cap on device names is lower)."""


class FleetBoard:
    """Thread-safe aggregate of a collection session."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._lock = threading.Lock()
        self._devices: dict[str, DeviceRow] = {}
        self._episodes = EpisodeTally()
        self._models = ModelTrack()
        self._inference = InferenceStats()
        self._dataset: dict[str, Any] | None = None
        self.bad_snapshots = 0
        """Ticks whose snapshot could not be made (strict JSON refused a value)."""
        self._snapshot = json.dumps(self._build(0), allow_nan=False)

    # ---- inputs (any thread) -----------------------------------------------------------

    def on_verdict(self, device: str, valid: bool, reasons: tuple[str, ...],
                   now_ns: int) -> None:
        """The validator's verdict on a frame of ``device``."""
        with self._lock:
            row = self._row(device)
            if row is not None:
                row.verdict(now_ns, valid, reasons)

    def on_episode_event(self, event: EpisodeEvent) -> None:
        """An episode event the bridge published."""
        with self._lock:
            self._episodes.event(event)

    def on_ack(self, device: str, payload: dict[str, Any], now_ns: int) -> None:
        """The dataset writer's ``episode_ack`` for ``device``."""
        with self._lock:
            row = self._devices.get(device)
            user = row.info.user if row is not None and row.info is not None else ''
            self._episodes.ack(device, payload, user, now_ns)

    def on_announced(self, announcement: dict[str, Any], now_ns: int) -> None:
        """A ``/dataset/episodes`` announcement."""
        with self._lock:
            self._episodes.saved(announcement, now_ns)
            if announcement.get('kind') == 'correction':
                self._models.correction(str(announcement.get('episode_id', '')), now_ns)

    def on_foresight(self, device: str, meta: ForesightMeta, now_ns: int) -> None:
        """A foresight relayed to ``device``'s phone."""
        with self._lock:
            row = self._row(device)
            if row is not None:
                row.model_version, row.foresight_ns = meta.model_version, now_ns
                row.foresights += 1
            self._models.foresight(meta.model_version, now_ns)
            self._inference.foresight(meta.server_latency_ms, meta.extra)

    def on_model(self, version: str | None, now_ns: int) -> None:
        """``/model/version``: the model in service."""
        with self._lock:
            self._models.model(version, now_ns)

    def on_trainer(self, status: dict[str, Any]) -> None:
        """``/trainer/status``."""
        with self._lock:
            self._models.trainer(status)

    def on_dataset(self, status: dict[str, Any]) -> None:
        """``/dataset/status``: the writer's data root."""
        with self._lock:
            self._dataset = status

    # ---- output ------------------------------------------------------------------------

    def tick(self, sessions: list[SessionView], now_ns: int) -> None:
        """Take the live sessions and build the snapshot viewers get."""
        live = {view.info.device: view for view in sessions}
        with self._lock:
            for device in live:
                self._row(device)
            for device, row in self._devices.items():
                row.update(live.get(device), now_ns)
            try:
                snapshot = json.dumps(self._build(now_ns), separators=(',', ':'),
                                      allow_nan=False)
            except ValueError as exc:     # a non-finite number got in: keep the last one
                self.bad_snapshots += 1
                LOG.warning('dashboard snapshot not updated: %s', exc)
                return
        self._snapshot = snapshot

    def snapshot_json(self) -> str:
        """The snapshot of the last tick (JSON text)."""
        return self._snapshot

    def snapshot(self) -> dict[str, Any]:
        """The snapshot of the last tick."""
        result: dict[str, Any] = json.loads(self._snapshot)
        return result

    def _row(self, device: str) -> DeviceRow | None:
        row = self._devices.get(device)
        if row is None and len(self._devices) < MAX_DEVICES:
            row = self._devices[device] = DeviceRow(device)
        return row

    def _build(self, now_ns: int) -> dict[str, Any]:
        return {
            'type': 'snapshot', 'server_time_ns': now_ns, 'period_s': self.period_s,
            'devices': [self._devices[d].row(now_ns) for d in sorted(self._devices)],
            'episodes': self._episodes.panel(),
            'models': self._models.panel(),
            'inference': self._inference.panel(),
            'dataset': self._dataset}
