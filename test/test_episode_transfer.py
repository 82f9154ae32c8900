"""Episode transfer between data roots: the writer's HTTP episode server and the mirror
(real bags on disk, a real HTTP server on loopback)."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from dataset_helpers import line_episode, make_meta, write_episode

from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.dataset.errors import DatasetError, MirrorError
from robopocket_ros.dataset.remote.access import client_tls, read_token_file
from robopocket_ros.dataset.remote.manifest import Manifest, sha256_of
from robopocket_ros.dataset.remote.mirror import EpisodeMirror
from robopocket_ros.dataset.remote.serving import (
    API,
    EpisodeServer,
    ServeSettings,
    episode_server,
)
from robopocket_ros.web.certificate import write_certificate

DEV = 'pocket_left'
S = 1_000_000_000


def _record(root: DataRoot, name: str, k: int, frames: int = 30) -> EpisodeRecord:
    start = 10**18 + k * 100 * S
    return write_episode(root, make_meta(name, DEV, start), line_episode(DEV, start, frames))


@pytest.fixture
def source(tmp_path: Path) -> Iterator[tuple[DataRoot, EpisodeServer]]:
    root = DataRoot(tmp_path / 'writer')
    root.acquire()
    server = EpisodeServer(root, '127.0.0.1', 0)
    server.start()
    try:
        yield root, server
    finally:
        server.stop()
        root.release()


@pytest.fixture
def target(tmp_path: Path) -> Iterator[DataRoot]:
    root = DataRoot(tmp_path / 'trainer')
    root.acquire()
    try:
        yield root
    finally:
        root.release()


def _url(server: EpisodeServer) -> str:
    return f'http://127.0.0.1:{server.port}'


def _same_files(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.iterdir())
    return names == sorted(p.name for p in b.iterdir()) and all(
        (a / n).read_bytes() == (b / n).read_bytes() for n in names)


def test_backfill_then_each_new_episode_arrives_once_and_whole(
        source: tuple[DataRoot, EpisodeServer], target: DataRoot) -> None:
    root, server = source
    first = [_record(root, f'ep{k}', k) for k in range(3)]
    mirror = EpisodeMirror(target, _url(server))
    arrived = mirror.sync()
    assert [r.meta.episode_id for r in arrived] == ['ep0', 'ep1', 'ep2']
    later = _record(root, 'ep3', 3)
    assert [r.meta.episode_id for r in mirror.sync()] == ['ep3']
    assert mirror.sync() == []                                    # exactly once
    assert [m.episode_id for m in target.load_index()] == ['ep0', 'ep1', 'ep2', 'ep3']
    for record in [*first, later]:
        assert _same_files(record.path, target.episodes_dir / record.meta.episode_id)
        assert target.episode(record.meta.episode_id).meta == record.meta
    assert mirror.stats.episodes == 4 and mirror.stats.resumed == 0
    assert not any(target.mirror_dir.iterdir())
    assert target.root_id() and target.root_id() != root.root_id()


def test_a_partial_file_is_continued_with_a_range_request(
        source: tuple[DataRoot, EpisodeServer], target: DataRoot) -> None:
    root, server = source
    record = _record(root, 'ep0', 0, frames=200)
    bag = next(p for p in record.path.iterdir() if p.suffix == '.mcap')
    data = bag.read_bytes()
    staging = target.mirror_dir / 'ep0'
    staging.mkdir(parents=True)
    (staging / bag.name).write_bytes(data[:len(data) // 3])      # the link dropped here
    mirror = EpisodeMirror(target, _url(server))
    mirror.sync()
    assert mirror.stats.resumed == 1 and mirror.stats.refetched == 0
    assert mirror.stats.bytes < len(data)                 # the first third was not sent again
    assert (target.episodes_dir / 'ep0' / bag.name).read_bytes() == data


def test_a_corrupt_partial_is_refetched_and_never_indexed_unverified(
        source: tuple[DataRoot, EpisodeServer], target: DataRoot) -> None:
    root, server = source
    record = _record(root, 'ep0', 0)
    bag = next(p for p in record.path.iterdir() if p.suffix == '.mcap')
    staging = target.mirror_dir / 'ep0'
    staging.mkdir(parents=True)
    (staging / bag.name).write_bytes(b'\0' * bag.stat().st_size)  # whole length, bad bytes
    (staging / 'stray.tmp').write_bytes(b'x')
    mirror = EpisodeMirror(target, _url(server))
    mirror.sync()
    assert mirror.stats.refetched == 1
    assert sha256_of(target.episodes_dir / 'ep0' / bag.name) == sha256_of(bag)
    assert not (target.episodes_dir / 'ep0' / 'stray.tmp').exists()


def test_an_unreachable_source_raises_and_leaves_the_root_as_it_was(
        source: tuple[DataRoot, EpisodeServer], target: DataRoot) -> None:
    root, server = source
    _record(root, 'ep0', 0)
    url = _url(server)
    server.stop()
    with pytest.raises(MirrorError, match='refused'):
        EpisodeMirror(target, url).sync()
    assert target.load_index() == []


def test_mirroring_a_root_into_itself_is_refused(
        source: tuple[DataRoot, EpisodeServer]) -> None:
    root, server = source
    with pytest.raises(MirrorError, match='this very data root'):
        EpisodeMirror(root, _url(server)).sync()


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def test_the_server_serves_finished_episodes_only_with_ranges(
        source: tuple[DataRoot, EpisodeServer]) -> None:
    root, server = source
    record = _record(root, 'ep0', 0)
    in_progress = root.begin(make_meta('ep1', DEV, 10**18 + 500 * S))   # still recording
    base = _url(server) + API
    status, _, body = _get(base)
    listing = json.loads(body)
    assert status == 200 and listing == {'root_id': root.root_id(), 'episodes': ['ep0']}
    manifest = Manifest.from_dict(json.loads(_get(f'{base}/ep0/manifest')[2]))
    assert {f.name for f in manifest.files} == {p.name for p in record.path.iterdir()}
    name = next(f.name for f in manifest.files if f.name.endswith('.mcap'))
    data = (record.path / name).read_bytes()
    status, headers, body = _get(f'{base}/ep0/files/{name}', {'Range': 'bytes=10-19'})
    assert (status, body) == (206, data[10:20])
    assert headers['Content-Range'] == f'bytes 10-19/{len(data)}'
    assert _get(f'{base}/ep0/files/{name}', {'Range': 'bytes=7-'})[2] == data[7:]
    assert _get(f'{base}/ep0/files/{name}')[2] == data
    for path in ('/ep1/manifest', '/ep0/files/..%2Findex.jsonl', '/ep0/files/nope',
                 '/../index.jsonl', '/ep0/files'):
        assert _get(base + path)[0] == 404, path
    assert _get(f'{base}/ep0/files/{name}', {'Range': 'lines=1-2'})[0] == 416
    in_progress.finish('complete', 10**18 + 501 * S)


def test_idle_connections_cost_bounded_threads_and_the_server_recovers(
        source: tuple[DataRoot, EpisodeServer]) -> None:
    import socket
    import threading
    import time

    from robopocket_ros.dataset.remote.serving import MAX_CONNECTIONS

    root, server = source
    _record(root, 'ep0', 0)
    before = threading.active_count()
    idle = [socket.create_connection(('127.0.0.1', server.port)) for _ in range(
        MAX_CONNECTIONS + 40)]
    try:
        deadline = time.monotonic() + 5
        while server.refused < 40 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.refused >= 40
        assert threading.active_count() <= before + MAX_CONNECTIONS
    finally:
        for sock in idle:
            sock.close()
    deadline = time.monotonic() + 10
    while _get(_url(server) + API)[0] != 200:
        assert time.monotonic() < deadline, 'the server did not recover'
        time.sleep(0.1)


def test_the_mirror_worker_survives_a_commit_that_fails_here_and_reports_it(
        source: tuple[DataRoot, EpisodeServer], target: DataRoot) -> None:
    import threading
    import time

    from robopocket_ros.dataset.remote.mirror import MirrorWorker

    root, server = source
    _record(root, 'ep0', 0)
    (target.episodes_dir / 'ep0').mkdir()          # a stray, unreadable directory in the way
    arrived: list[EpisodeRecord] = []
    worker = MirrorWorker(EpisodeMirror(target, _url(server)), arrived.append, retry_s=0.1)
    worker.start()
    try:
        deadline = time.monotonic() + 10
        while worker.failures < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert worker.failures >= 2 and 'already exists' in worker.last_error
        assert any(t.name == 'episode-mirror' for t in threading.enumerate())   # still trying
        (target.episodes_dir / 'ep0').rmdir()
        while not arrived and time.monotonic() < deadline + 10:
            time.sleep(0.05)
    finally:
        worker.stop()
    assert [r.meta.episode_id for r in arrived] == ['ep0'] and worker.failures == 0


TOKEN = 'trainer-credential-0123456789abcdef'


def _token_file(path: Path, token: str = TOKEN) -> Path:
    path.write_text(token + '\n', encoding='utf8')
    return path


def test_with_a_token_every_route_needs_it_and_the_mirror_with_it_mirrors(
        tmp_path: Path, target: DataRoot) -> None:
    root = DataRoot(tmp_path / 'writer')
    root.acquire()
    server = episode_server(root, ServeSettings(
        host='127.0.0.1', port=0, token_file=str(_token_file(tmp_path / 'token'))))
    server.start()
    try:
        record = _record(root, 'ep0', 0)
        name = next(p.name for p in record.path.iterdir())
        base = _url(server) + API
        for path in ('', '/ep0/manifest', f'/ep0/files/{name}', '/nope'):
            for headers in ({}, {'Authorization': 'Bearer wrong-token-0123456789'},
                            {'Authorization': TOKEN}):
                status, answer, body = _get(base + path, headers)
                assert status == 401 and answer['WWW-Authenticate'] == 'Bearer', path
                assert b'ep0' not in body and len(body) < 100
        assert server.unauthorized == 12
        with pytest.raises(MirrorError, match=r'401.*none was given'):
            EpisodeMirror(target, _url(server)).sync()
        with pytest.raises(MirrorError, match=r'401.*not it'):
            EpisodeMirror(target, _url(server), token='wrong-token-0123456789').sync()
        assert target.load_index() == []
        mirror = EpisodeMirror(target, _url(server), token=read_token_file(tmp_path / 'token'))
        assert [r.meta.episode_id for r in mirror.sync()] == ['ep0']
        assert _same_files(record.path, target.episodes_dir / 'ep0')
    finally:
        server.stop()
        root.release()


def test_over_tls_the_mirror_trusts_the_writers_certificate_and_refuses_another(
        tmp_path: Path, target: DataRoot) -> None:
    mine = write_certificate(tmp_path / 'mine', ['127.0.0.1'])
    other = write_certificate(tmp_path / 'other', ['127.0.0.1'])
    root = DataRoot(tmp_path / 'writer')
    root.acquire()
    settings = ServeSettings(host='127.0.0.1', port=0, tls_cert=str(mine.cert),
                             tls_key=str(mine.key),
                             token_file=str(_token_file(tmp_path / 'token')))
    server = episode_server(root, settings)
    server.start()
    try:
        record = _record(root, 'ep0', 0)
        url = settings.url(server.port)
        assert url == f'https://127.0.0.1:{server.port}'
        with pytest.raises(MirrorError, match='CERTIFICATE_VERIFY_FAILED'):
            EpisodeMirror(target, url, token=TOKEN, tls=client_tls(str(other.cert))).sync()
        with pytest.raises(MirrorError):                     # plain http to the TLS port
            EpisodeMirror(target, _url(server), token=TOKEN).sync()
        mirror = EpisodeMirror(target, url, token=TOKEN, tls=client_tls(str(mine.cert)))
        assert [r.meta.episode_id for r in mirror.sync()] == ['ep0']
        assert _same_files(record.path, target.episodes_dir / 'ep0')
    finally:
        server.stop()
        root.release()


def test_serve_settings_it_cannot_use_are_refused_with_the_reason(tmp_path: Path) -> None:
    root = DataRoot(tmp_path / 'writer')
    cases = [
        (ServeSettings(host='127.0.0.1', port=0, token_file=str(tmp_path / 'missing')),
         'cannot read the token file'),
        (ServeSettings(host='127.0.0.1', port=0,
                       token_file=str(_token_file(tmp_path / 'short', 'abc'))),
         'at least 16 characters'),
        (ServeSettings(host='127.0.0.1', port=0, tls_cert=str(tmp_path / 'cert.pem')),
         'go together'),
        (ServeSettings(host='127.0.0.1', port=0, tls_cert=str(tmp_path / 'cert.pem'),
                       tls_key=str(tmp_path / 'key.pem')), 'cannot load'),
    ]
    for settings, message in cases:
        with pytest.raises(DatasetError, match=message):
            episode_server(root, settings)
