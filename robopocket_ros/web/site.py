"""The files of the web phone, loaded once from the package, and the URL a phone opens.

The bridge answers a plain HTTP ``GET`` with one of these files (or 404); only WebSocket
upgrades reach the protocol. Nothing is read from disk per request and no request names a
path on disk: the site is a fixed map from URL path to bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import PurePath
from types import MappingProxyType
from urllib.parse import quote, urlencode

from robopocket_ros.web.errors import WebError

STATIC_PACKAGE = 'robopocket_ros.web'
STATIC_FOLDER = 'static'
INDEX = 'index.html'
PAGE_PATHS = ('/', '/index.html')
"""URL paths that serve the phone page."""
DASHBOARD = 'dashboard.html'
DASHBOARD_PAGE = '/dashboard'
"""The URL path of the fleet dashboard page."""

CONTENT_TYPES = MappingProxyType({
    '.html': 'text/html; charset=utf-8',
    '.js': 'text/javascript; charset=utf-8',
    '.css': 'text/css; charset=utf-8',
    '.png': 'image/png',
    '.svg': 'image/svg+xml',
    '.txt': 'text/plain; charset=utf-8',
})
"""The file types the site holds; other files in the folder are not served."""

SECURITY_HEADERS = MappingProxyType({
    'Cache-Control': 'no-cache',
    'X-Content-Type-Options': 'nosniff',
    'Referrer-Policy': 'no-referrer',
    'Content-Security-Policy': (
        "default-src 'self'; script-src 'self'; style-src 'self'; "
        "img-src 'self' blob: data:; media-src 'self' blob: mediastream:; "
        "connect-src 'self' ws: wss:; frame-ancestors 'none'"),
    'Permissions-Policy': 'camera=(self), xr-spatial-tracking=(self)',
})
"""Headers of every response: the page runs only its own scripts and connects only to
the bridge that served it."""



@dataclass(frozen=True)
class StaticFile:
    """One file of the site."""

    body: bytes
    content_type: str


class WebSite:
    """URL path → file, fixed at construction."""

    def __init__(self, files: dict[str, StaticFile]) -> None:
        if '/' + INDEX not in files:
            raise WebError(f'the web phone has no {INDEX}')
        self._files = dict(files)
        for path in PAGE_PATHS:
            self._files[path] = files['/' + INDEX]
        if '/' + DASHBOARD in files:
            self._files[DASHBOARD_PAGE] = files['/' + DASHBOARD]

    @classmethod
    def packaged(cls) -> WebSite:
        """The site shipped in this package (``robopocket_ros/web/static``)."""
        folder = resources.files(STATIC_PACKAGE).joinpath(STATIC_FOLDER)
        if not folder.is_dir():
            raise WebError(f'the web phone is not installed: {STATIC_PACKAGE}/'
                               f'{STATIC_FOLDER} is missing (reinstall the package)')
        files = {}
        for entry in folder.iterdir():
            suffix = PurePath(entry.name).suffix
            if entry.is_file() and suffix in CONTENT_TYPES:
                files['/' + entry.name] = StaticFile(entry.read_bytes(), CONTENT_TYPES[suffix])
        return cls(files)

    def lookup(self, path: str) -> StaticFile | None:
        """The file a request path names (query string ignored), or None."""
        return self._files.get(path.split('?', 1)[0].split('#', 1)[0])

    @property
    def paths(self) -> list[str]:
        """Every URL path served."""
        return sorted(self._files)


def phone_url(host: str, port: int, token: str, *, tls: bool = True, device: str = '',
              user: str = '', task: str = '', synthetic: bool = False) -> str:
    """The link a phone opens: ``SCHEME://HOST:PORT/?device=…#token=TOKEN`` (the token in
    the fragment never reaches a server log)."""
    query = {key: value for key, value in
             (('device', device), ('user', user), ('task', task)) if value}
    if synthetic:
        query['pose'] = 'synthetic'
    scheme = 'https' if tls else 'http'
    netloc = f'[{host}]' if ':' in host else host
    search = f'?{urlencode(query, quote_via=quote)}' if query else ''
    return f'{scheme}://{netloc}:{port}/{search}#token={quote(token, safe="")}'
