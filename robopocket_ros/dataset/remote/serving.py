"""A read-only HTTP server of a data root's finished episodes, for trainers on other hosts.

Resume comes from HTTP itself: a client that lost the link asks for the rest of a file with
a ``Range`` header. Routes (JSON unless a file)::

    GET /v1/episodes                          {"root_id", "episodes": [id, ...]} (index order)
    GET /v1/episodes/<id>/manifest            {"episode", "files": [{name, size, sha256}]}
    GET /v1/episodes/<id>/files/<name>        the file (Range: bytes=START- or START-END)

Only finished episodes are served (never ``.incoming/``), only names their manifest lists,
and at most ``MAX_TRANSFERS`` requests at a time (more: 503). With a token
(:mod:`~robopocket_ros.dataset.remote.access`) every route needs ``Authorization: Bearer
<token>``; a request without it gets 401 before any file or index is read. With TLS the
handshake runs in the connection's own thread, under the connection cap and the socket
timeout, so silent handshakes cost bounded threads and memory.
"""

from __future__ import annotations

import json
import logging
import re
import ssl
import threading
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from robopocket_ros.dataset.catalogue.root import Catalogue
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import check_episode_id
from robopocket_ros.dataset.remote.access import authorized, read_token_file, server_tls
from robopocket_ros.dataset.remote.manifest import ManifestCache
from robopocket_ros.util.config_meta import setting

LOG = logging.getLogger(__name__)

API = '/v1/episodes'
MAX_TRANSFERS = 8
"""Requests served at once; a ninth gets 503 and retries."""
MAX_CONNECTIONS = 32
"""Open connections at most (each has a thread); more are closed at once."""
SOCKET_TIMEOUT_S = 30.0
"""A client that sends or reads nothing for this long is dropped."""
COPY_CHUNK = 1 << 20
_RANGE = re.compile(r'bytes=(\d+)-(\d*)')
LOOPBACK = ('127.0.0.1', '::1', 'localhost')


@dataclass(frozen=True)
class ServeSettings:
    """Where the dataset writer serves its finished episodes (``serve.*`` parameters)."""

    host: str = setting('', "interface to serve finished episodes on over HTTP, for "
                        "trainers on other hosts ('': off; 0.0.0.0: every interface)")
    port: int = setting(8766, 'TCP port of the episode server (0: any free port)',
                        range=(0, 65535))
    advertise: str = setting('', 'the address other hosts reach this one at, for the URL '
                             "the announcements carry ('': host)")
    token_file: str = setting('', 'file holding the token every request must carry (Bearer); '
                              "'': anyone who reaches the port reads every episode")
    tls_cert: str = setting('', "certificate for https (robopocket cert); '': plain http")
    tls_key: str = setting('', 'private key of tls_cert')

    def url(self, port: int) -> str:
        """The server's URL as announced ('' when off)."""
        if not self.host:
            return ''
        address = self.advertise or self.host
        scheme = 'https' if self.tls_cert else 'http'
        return (f'{scheme}://[{address}]:{port}' if ':' in address
                else f'{scheme}://{address}:{port}')


class EpisodeServer:
    """Serves ``root``'s finished episodes on ``host:port`` from a background thread, to
    requests carrying ``token`` (None: to anyone), over ``tls`` when given."""

    def __init__(self, root: Catalogue, host: str, port: int, token: str | None = None,
                 tls: ssl.SSLContext | None = None) -> None:
        self.root = root
        self.token = token
        self.manifests = ManifestCache()
        self.slots = threading.BoundedSemaphore(MAX_TRANSFERS)
        """Requests in progress take one (non-blocking: none left is 503)."""
        self.unauthorized = 0
        """Requests refused 401 (no or a wrong token)."""
        try:
            self._http = _BoundedServer((host, port), _Handler, tls)
        except OSError as exc:
            raise DatasetError(f'cannot serve episodes on {host}:{port}: {exc}') from exc
        self._http.daemon_threads = True
        self._http.episodes = self  # type: ignore[attr-defined]
        self._thread = threading.Thread(target=self._http.serve_forever,
                                        name='episode-server', daemon=True)

    @property
    def refused(self) -> int:
        """Connections closed at once because MAX_CONNECTIONS were open."""
        return self._http.refused

    @property
    def port(self) -> int:
        """The port listened on (the real one when 0 was asked for)."""
        return int(self._http.server_address[1])

    def start(self) -> None:
        """Start serving."""
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and close the socket."""
        if self._thread.is_alive():
            self._http.shutdown()
        self._http.server_close()

    def listing(self) -> dict[str, Any]:
        """The episode list document."""
        return {'root_id': self.root.root_id(),
                'episodes': [m.episode_id for m in self.root.load_index()]}

    def bag(self, episode_id: str) -> Path:
        """The finished bag of an indexed episode; DatasetError if there is none."""
        if episode_id not in {m.episode_id for m in self.root.load_index()}:
            raise DatasetError(f'no finished episode {episode_id!r}')
        return self.root.episodes_dir / check_episode_id(episode_id)


class _BoundedServer(ThreadingHTTPServer):
    """A thread per connection, for at most MAX_CONNECTIONS connections at once: a peer
    that opens many and sends nothing costs bounded threads (each closed after
    SOCKET_TIMEOUT_S)."""

    request_queue_size = 64
    """The listen backlog: connections beyond it wait for the kernel's SYN retries."""

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler],
                 tls: ssl.SSLContext | None = None) -> None:
        self._tls = tls
        self._open = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self.refused = 0
        """Connections closed at once because MAX_CONNECTIONS were open."""
        super().__init__(address, handler)

    def get_request(self) -> tuple[Any, Any]:
        """Accept; with TLS, wrap without the handshake (the connection's thread does it)."""
        sock, address = super().get_request()
        if self._tls is not None:
            sock = self._tls.wrap_socket(sock, server_side=True,
                                         do_handshake_on_connect=False)
        return sock, address

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self._open.acquire(blocking=False):
            self.refused += 1
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._open.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            if isinstance(request, ssl.SSLSocket):
                request.settimeout(SOCKET_TIMEOUT_S)
                try:
                    request.do_handshake()
                except (OSError, ssl.SSLError) as exc:
                    LOG.debug('episode server: TLS handshake with %s failed: %s',
                              client_address, exc)
                    self.shutdown_request(request)
                    return
            super().process_request_thread(request, client_address)
        finally:
            self._open.release()


class _Handler(BaseHTTPRequestHandler):
    server_version = 'robopocket-episodes/1'
    protocol_version = 'HTTP/1.1'
    timeout = SOCKET_TIMEOUT_S

    @property
    def episodes(self) -> EpisodeServer:
        server: EpisodeServer = self.server.episodes  # type: ignore[attr-defined]
        return server

    def log_message(self, format: str, *args: Any) -> None:
        LOG.debug('episode server: ' + format, *args)

    def do_GET(self) -> None:
        if not authorized(self.headers.get('Authorization'), self.episodes.token):
            self.episodes.unauthorized += 1
            self.close_connection = True
            self._send_json(HTTPStatus.UNAUTHORIZED, {'error': 'a token is required'},
                            {'WWW-Authenticate': 'Bearer'})
            return
        if not self.episodes.slots.acquire(blocking=False):
            self._send_json(HTTPStatus.SERVICE_UNAVAILABLE, {'error': 'busy, retry'})
            return
        try:
            self._route()
        except DatasetError as exc:
            self._send_json(HTTPStatus.NOT_FOUND, {'error': str(exc)})
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            self.close_connection = True
        finally:
            self.episodes.slots.release()

    def _route(self) -> None:
        parts = self.path.split('?', 1)[0].rstrip('/').split('/')
        if '/'.join(parts) == API:
            self._send_json(HTTPStatus.OK, self.episodes.listing())
            return
        if len(parts) == 5 and '/'.join(parts[:3]) == API and parts[4] == 'manifest':
            bag = self.episodes.bag(parts[3])
            self._send_json(HTTPStatus.OK, self.episodes.manifests.manifest(bag).to_dict())
            return
        if len(parts) == 6 and '/'.join(parts[:3]) == API and parts[4] == 'files':
            bag = self.episodes.bag(parts[3])
            names = {f.name for f in self.episodes.manifests.manifest(bag).files}
            if parts[5] not in names:
                raise DatasetError(f'episode {parts[3]} has no file {parts[5]!r}')
            self._send_file(bag / parts[5])
            return
        self._send_json(HTTPStatus.NOT_FOUND, {'error': f'no route {self.path[:200]!r}'})

    def _send_json(self, status: HTTPStatus, body: dict[str, Any],
                   headers: dict[str, str] | None = None) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        self.send_header('Content-Type', 'application/json')
        self.send_header('Content-Length', str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _send_file(self, path: Path) -> None:
        size = path.stat().st_size
        start, end = 0, size - 1
        header = self.headers.get('Range')
        match = _RANGE.fullmatch(header.strip()) if header else None
        if header and match is None:
            self._send_json(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE,
                            {'error': 'only Range: bytes=START- or START-END'})
            return
        if match is not None:
            start = int(match.group(1))
            end = min(int(match.group(2)), size - 1) if match.group(2) else size - 1
            if start > end and not (start == size and size == 0):
                self.send_response(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
                self.send_header('Content-Range', f'bytes */{size}')
                self.send_header('Content-Length', '0')
                self.end_headers()
                return
        length = max(0, end - start + 1)
        self.send_response(HTTPStatus.PARTIAL_CONTENT if match else HTTPStatus.OK)
        self.send_header('Content-Type', 'application/octet-stream')
        self.send_header('Accept-Ranges', 'bytes')
        self.send_header('Content-Length', str(length))
        if match:
            self.send_header('Content-Range', f'bytes {start}-{end}/{size}')
        self.end_headers()
        with path.open('rb') as handle:
            handle.seek(start)
            _copy(handle, self.wfile, length)


def episode_server(root: Catalogue, settings: ServeSettings) -> EpisodeServer:
    """The server the ``serve.*`` settings describe (not started); DatasetError for a token
    file or certificate it cannot use, or a port it cannot bind."""
    if bool(settings.tls_cert) != bool(settings.tls_key):
        raise DatasetError('serve.tls_cert and serve.tls_key go together: set both or neither')
    token = read_token_file(settings.token_file) if settings.token_file else None
    tls = server_tls(settings.tls_cert, settings.tls_key) if settings.tls_cert else None
    if token is None and settings.host not in LOOPBACK:
        LOG.warning('the episode server on %s:%d has no serve.token_file: anyone who reaches '
                    'it reads every episode', settings.host, settings.port)
    return EpisodeServer(root, settings.host, settings.port, token, tls)


def _copy(source: Any, target: Any, length: int) -> None:
    """Copy ``length`` bytes in chunks."""
    while length > 0:
        chunk = source.read(min(COPY_CHUNK, length))
        if not chunk:
            break
        target.write(chunk)
        length -= len(chunk)


__all__ = ['API', 'EpisodeServer', 'ServeSettings', 'episode_server']
