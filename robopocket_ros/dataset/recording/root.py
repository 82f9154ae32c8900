"""The data root a recorder writes: the catalogue with the writer lock taken, crash
recovery and episode writers (docs/dataset.md)."""

from __future__ import annotations

import uuid

from robopocket_ros.dataset.catalogue.labels import finish_pending
from robopocket_ros.dataset.catalogue.root import ROOT_ID_NAME, Catalogue
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.dataset.recording.recovery import RecoveryReport, recover
from robopocket_ros.dataset.recording.writer import EpisodeWriter
from robopocket_ros.util.atomic import write_atomic


class DataRoot(Catalogue):
    """One dataset directory: list and filter episodes; record them when holding the lock."""

    def acquire(self) -> RecoveryReport:
        """Take the writer lock (one writer per root), create the layout and recover.

        Raises DatasetError if another process holds the lock.
        """
        for path in (self.root, self.episodes_dir, self.incoming, self.quarantine):
            path.mkdir(parents=True, exist_ok=True)
        self._lock.acquire()
        if not self.root_id():
            write_atomic(self.root / ROOT_ID_NAME, uuid.uuid4().hex + '\n')
        report = self.recover()
        finish_pending(self)
        self.ensure_index()
        return report

    def begin(self, meta: EpisodeMeta) -> EpisodeWriter:
        """Start recording an episode under ``.incoming/``."""
        self._lock.require()
        return EpisodeWriter(self, meta)

    def recover(self) -> RecoveryReport:
        """Finalise (as ``incomplete``) or quarantine everything a crash left in ``.incoming/``."""
        self._lock.require()
        return recover(self)
