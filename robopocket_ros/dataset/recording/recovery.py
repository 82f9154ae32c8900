"""Start-up recovery: what a crash left in ``.incoming/`` is finalised or quarantined.

A bag that was closed but not moved is committed as it is; a bag cut off mid-write is
rewritten from its readable messages (:mod:`~robopocket_ros.dataset.recording.salvage`) and
committed as ``incomplete``; what cannot be read goes to ``quarantine/<episode_id>/`` with
``REASON.txt``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2.metadata import parse_qos

from robopocket_ros.dataset.catalogue.index import EpisodeRecord, read_bag_meta
from robopocket_ros.dataset.catalogue.root import Catalogue
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.dataset.recording.salvage import salvage_mcap
from robopocket_ros.dataset.recording.tf import DERIVED_TOPICS
from robopocket_ros.dataset.recording.writer import EpisodeWriter
from robopocket_ros.util.atomic import fsync_path

LOG = logging.getLogger(__name__)

RECOVERED_REASON = 'recovered after the writer stopped mid-episode'


@dataclass
class RecoveryReport:
    """What start-up recovery found in ``.incoming/``."""

    recovered: list[EpisodeRecord] = field(default_factory=list)
    quarantined: list[tuple[str, Path, str]] = field(default_factory=list)
    """``(episode_id, quarantine path, reason)`` of each bag that could not be read."""

    @property
    def clean(self) -> bool:
        """True when nothing was left over."""
        return not self.recovered and not self.quarantined


def recover(root: Catalogue) -> RecoveryReport:
    """Finalise (as ``incomplete``) or quarantine everything a crash left in ``.incoming/``."""
    report = RecoveryReport()
    if root.recovering.exists():
        shutil.rmtree(root.recovering)
    if not root.incoming.is_dir():
        return report
    ids = sorted({p.name[:-5] if p.name.endswith('.json') else p.name
                  for p in root.incoming.iterdir() if not p.name.startswith('.')})
    for episode_id in ids:
        bag = root.incoming / episode_id
        sidecar = root.incoming / f'{episode_id}.json'
        try:
            record = _recover_one(root, episode_id, bag, sidecar)
        except (DatasetError, OSError) as exc:     # a CdrError is a DatasetError
            where = _quarantine(root, episode_id, bag, sidecar, str(exc))
            LOG.error('episode %s could not be recovered (%s): moved to %s',
                      episode_id, exc, where)
            report.quarantined.append((episode_id, where, str(exc)))
            continue
        if record is not None:
            LOG.warning('recovered episode %s (%d frames) as %s', episode_id,
                        record.meta.frames, record.meta.status)
            report.recovered.append(record)
    return report


def _recover_one(root: Catalogue, episode_id: str, bag: Path, sidecar: Path,
                 ) -> EpisodeRecord | None:
    if (root.episodes_dir / episode_id).is_dir():
        # Committed (or recovered) already; only the leftovers of cleaning up remain.
        shutil.rmtree(bag, ignore_errors=True)
        sidecar.unlink(missing_ok=True)
        return None
    if (bag / 'metadata.yaml').is_file():
        # Closed but not yet moved: the bag is whole.
        meta = read_bag_meta(bag)
        sidecar.unlink(missing_ok=True)
        return root.commit(bag, meta)
    if not sidecar.is_file():
        if not bag.exists():
            return None
        raise DatasetError('bag without start metadata (.json sidecar)')
    try:
        start = EpisodeMeta.from_dict(json.loads(sidecar.read_text(encoding='utf8')))
    except (json.JSONDecodeError, DatasetError) as exc:
        raise DatasetError(f'unreadable start metadata {sidecar.name}: {exc}') from exc
    mcap = bag / f'{episode_id}.mcap'
    if not mcap.is_file():
        if bag.exists():
            raise DatasetError(f'{bag} has no {mcap.name}')
        sidecar.unlink()  # crashed before the bag was opened: nothing was recorded
        return None
    salvage = salvage_mcap(mcap)
    if not salvage.messages:
        raise DatasetError(f'no readable message in {mcap.name} ({salvage.stopped_at})')
    root.recovering.mkdir(exist_ok=True)
    writer = EpisodeWriter(root, start, scratch=root.recovering)
    try:
        for cid, log_time, data in sorted(salvage.messages, key=lambda m: m[1]):
            channel = salvage.channels[cid]
            if channel.topic in DERIVED_TOPICS:
                continue                 # the writer derives them again from the rest
            qos = parse_qos(channel.metadata.get('offered_qos_profiles', ''))
            writer.write(channel.topic, channel.msgtype, data, log_time, qos)
        stop_ns = max(m[1] for m in salvage.messages)
        meta = writer.close(status='incomplete', stop_ns=stop_ns, reason=RECOVERED_REASON)
    except BaseException:
        writer.abort()
        raise
    record = root.commit(writer.path, meta)
    shutil.rmtree(bag)
    sidecar.unlink()
    fsync_path(root.incoming)
    return record


def _quarantine(root: Catalogue, episode_id: str, bag: Path, sidecar: Path, reason: str) -> Path:
    base = root.quarantine / episode_id
    target, n = base, 1
    while target.exists():
        target, n = base.with_name(f'{episode_id}.{n}'), n + 1
    target.mkdir(parents=True)
    if bag.exists():
        os.rename(bag, target / 'bag')
    if sidecar.exists():
        os.rename(sidecar, target / 'start.json')
    (target / 'REASON.txt').write_text(reason + '\n', encoding='utf8')
    fsync_path(target)
    fsync_path(root.incoming)
    return target
