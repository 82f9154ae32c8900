"""Copy another host's finished episodes into this data root, resumably and exactly once.

A trainer whose data root is not the writer's runs an :class:`EpisodeMirror` against the
writer's :mod:`~robopocket_ros.dataset.remote.serving` URL. Each episode is downloaded file by file
into ``.mirror/<id>/`` (a partial file is continued with an HTTP Range request after a link
drop or a restart), every file is checked against the manifest's sha256, and only then is
the bag committed into ``episodes/`` and the index (the same atomic commit the writer uses).
An episode the index already holds is never fetched again. Every request carries the
trainer's token when it has one, over TLS trusting only the given certificate for an
``https`` URL (:mod:`~robopocket_ros.dataset.remote.access`).
"""

from __future__ import annotations

import json
import logging
import shutil
import ssl
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from robopocket_ros.dataset.catalogue.index import read_bag_meta
from robopocket_ros.dataset.catalogue.root import Catalogue, EpisodeRecord
from robopocket_ros.dataset.errors import DatasetError, MirrorError
from robopocket_ros.dataset.meta import check_episode_id
from robopocket_ros.dataset.remote.access import authorization
from robopocket_ros.dataset.remote.manifest import FileEntry, Manifest, sha256_of
from robopocket_ros.dataset.remote.serving import API

LOG = logging.getLogger(__name__)

TIMEOUT_S = 10.0
"""Seconds without a byte from the server before a request counts as failed."""
CHUNK = 1 << 20
"""Bytes written at a time (memory stays flat for episodes of any size)."""
MAX_LISTING_BYTES = 64 << 20
"""Largest JSON document (listing, manifest) accepted from the server."""


@dataclass
class MirrorStats:
    """What the mirror has done since it started."""

    episodes: int = 0
    bytes: int = 0
    resumed: int = 0
    """Files continued from a partial download."""
    refetched: int = 0
    """Files downloaded again because their sha256 did not match."""


class EpisodeMirror:
    """Mirrors the episodes served at ``url`` (``http://HOST:PORT`` or ``https://…``) into
    ``root``, whose writer lock the caller holds; requests carry ``token`` when given, and
    ``tls`` says which server certificate to trust."""

    def __init__(self, root: Catalogue, url: str,
                 progress: Callable[[str, int, int], None] | None = None,
                 token: str | None = None, tls: ssl.SSLContext | None = None) -> None:
        self.root = root
        self.url = url.rstrip('/')
        self._token = token
        self._tls = tls
        self.stats = MirrorStats()
        self._progress = progress

    def remote(self) -> tuple[str, list[str]]:
        """The source's root id and its finished episodes, in index order."""
        data = self._json(API)
        try:
            return str(data['root_id']), [check_episode_id(str(e)) for e in data['episodes']]
        except (KeyError, TypeError) as exc:
            raise MirrorError(f'{self.url}: bad episode list: {exc!r}') from exc

    def local(self) -> set[str]:
        """Episodes this root already holds."""
        return {m.episode_id for m in self.root.load_index()}

    def sync(self, arrived: Callable[[EpisodeRecord], None] | None = None,
             stop: threading.Event | None = None) -> list[EpisodeRecord]:
        """Fetch every source episode this root lacks, oldest first, handing each to
        ``arrived`` as soon as it is committed; returns them. Raises MirrorError on the
        first failure (what arrived before it stays); ``stop`` ends it between episodes."""
        root_id, episodes = self.remote()
        if root_id and root_id == self.root.root_id():
            raise MirrorError(f'{self.url} serves this very data root: nothing to mirror')
        have = self.local()
        records = []
        for episode in episodes:
            if stop is not None and stop.is_set():
                break
            if episode not in have:
                records.append(self.fetch(episode))
                if arrived is not None:
                    arrived(records[-1])
        return records

    def fetch(self, episode_id: str) -> EpisodeRecord:
        """Download, verify and commit one episode."""
        manifest = Manifest.from_dict(self._json(
            f'{API}/{quote(check_episode_id(episode_id))}/manifest'))
        if manifest.episode != episode_id:
            raise MirrorError(f'{self.url} answered the manifest of {manifest.episode} for '
                              f'{episode_id}')
        staging = self.root.mirror_dir / episode_id
        staging.mkdir(parents=True, exist_ok=True)
        for leftover in staging.iterdir():
            if leftover.name not in {f.name for f in manifest.files}:
                leftover.unlink()
        for entry in manifest.files:
            self._fetch_file(episode_id, entry, staging / entry.name)
        try:
            meta = read_bag_meta(staging)
        except DatasetError as exc:
            shutil.rmtree(staging)
            raise MirrorError(f'episode {episode_id} from {self.url} is not a readable bag: '
                              f'{exc}') from exc
        if meta.episode_id != episode_id:
            shutil.rmtree(staging)
            raise MirrorError(f'{self.url} sent episode {meta.episode_id} as {episode_id}')
        record = self.root.commit(staging, meta)
        self.stats.episodes += 1
        LOG.info('mirrored episode %s (%.1f MB) from %s', episode_id, manifest.size / 1e6,
                 self.url)
        return record

    def _fetch_file(self, episode_id: str, entry: FileEntry, target: Path) -> None:
        for attempt in range(2):
            have = target.stat().st_size if target.exists() else 0
            if have > entry.size:
                target.unlink()
                have = 0
            if have < entry.size:
                self.stats.resumed += have > 0
                self._download(episode_id, entry, target, have)
            if sha256_of(target) == entry.sha256:
                return
            LOG.warning('episode %s: %s does not match its sha256 (try %d): fetching it '
                        'again', episode_id, entry.name, attempt + 1)
            target.unlink()
            self.stats.refetched += 1
        raise MirrorError(f'episode {episode_id}: {entry.name} from {self.url} does not match '
                          'its sha256 twice')

    def _download(self, episode_id: str, entry: FileEntry, target: Path, start: int) -> None:
        path = f'{API}/{quote(episode_id)}/files/{quote(entry.name)}'
        request = self._request(path, {'Range': f'bytes={start}-'} if start else {})
        try:
            with self._open(request) as response, \
                    target.open('ab' if start else 'wb') as out:
                if start and response.status != 206:
                    raise MirrorError(f'{self.url} ignored the Range of {entry.name}')
                done = start
                while chunk := response.read(CHUNK):
                    out.write(chunk)
                    done += len(chunk)
                    self.stats.bytes += len(chunk)
                    if self._progress is not None:
                        self._progress(f'{episode_id}/{entry.name}', done, entry.size)
        except (OSError, urllib.error.URLError) as exc:
            raise MirrorError(f'{self.url}: {entry.name} of {episode_id} cut at '
                              f'{target.stat().st_size if target.exists() else 0} of '
                              f'{entry.size} bytes: {exc}') from exc

    def _request(self, path: str, headers: dict[str, str]) -> urllib.request.Request:
        if self._token is not None:
            headers = {**headers, 'Authorization': authorization(self._token)}
        return urllib.request.Request(self.url + path, headers=headers)

    def _open(self, request: urllib.request.Request) -> Any:
        """urlopen with the TLS context; a 401 says which setting to fix."""
        try:
            return urllib.request.urlopen(request, timeout=TIMEOUT_S, context=self._tls)
        except urllib.error.HTTPError as exc:
            if exc.code == 401:
                raise MirrorError(
                    f'{self.url}: 401, the episode server wants a token '
                    f"({'this one is not it' if self._token else 'none was given'}: the "
                    "trainer's mirror_token_file must hold the writer's serve.token_file "
                    'token)') from exc
            raise

    def _json(self, path: str) -> Any:
        try:
            with self._open(self._request(path, {})) as response:
                body = response.read(MAX_LISTING_BYTES + 1)
        except (OSError, urllib.error.URLError) as exc:
            raise MirrorError(f'{self.url}{path}: {exc}') from exc
        if len(body) > MAX_LISTING_BYTES:
            raise MirrorError(f'{self.url}{path}: answer larger than {MAX_LISTING_BYTES} B')
        try:
            return json.loads(body)
        except json.JSONDecodeError as exc:
            raise MirrorError(f'{self.url}{path}: not JSON: {exc}') from exc


class MirrorWorker:
    """Runs :meth:`EpisodeMirror.sync` in its own thread whenever woken (a new episode was
    announced) and every ``rescan_s``; after a failure (link down, source restarting, a
    full disk here) it retries every ``retry_s``. ``arrived`` is called with each committed
    episode."""

    def __init__(self, mirror: EpisodeMirror, arrived: Callable[[EpisodeRecord], None],
                 retry_s: float = 2.0, rescan_s: float = 30.0) -> None:
        self.mirror = mirror
        self._arrived = arrived
        self._retry_s = retry_s
        self._rescan_s = rescan_s
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.failures = 0
        """Failed syncs in a row (0: the last one succeeded)."""
        self.last_error = ''
        self._thread = threading.Thread(target=self._run, name='episode-mirror', daemon=True)

    def report(self) -> dict[str, Any]:
        """JSON-ready state: source, stats, failures in a row and the last error."""
        return {'url': self.mirror.url, **asdict(self.mirror.stats),
                'failures': self.failures, 'last_error': self.last_error}

    def start(self) -> None:
        """Start the thread; the first sync (the backfill) begins at once."""
        self._wake.set()
        self._thread.start()

    def wake(self) -> None:
        """Sync now (thread-safe)."""
        self._wake.set()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop after the file being downloaded (a partial one is resumed next time)."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self._retry_s if self.failures else self._rescan_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.mirror.sync(self._arrived, self._stop)
            except (DatasetError, OSError) as exc:   # the link, the source, or our disk
                if not self.failures:
                    LOG.warning('episode mirror: %s (retrying every %g s)', exc,
                                self._retry_s)
                self.failures += 1
                self.last_error = str(exc)
                continue
            if self.failures:
                LOG.info('episode mirror: %s reachable again after %d failed tries',
                         self.mirror.url, self.failures)
            self.failures, self.last_error = 0, ''
