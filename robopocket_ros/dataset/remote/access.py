"""Who may read the episode server, and over what: a bearer token and optional TLS.

The dataset writer's episode server serves camera images of the lab and its people, so a
lab that serves them beyond loopback gives the server a token file (``serve.token_file``)
and, for encryption, the certificate ``robopocket cert`` writes (``serve.tls_cert``,
``serve.tls_key``). The trainer reads the same token from its own file
(``mirror_token_file``: never a parameter value, so never on a command line or in a log)
and trusts the server's certificate from ``mirror_ca_file``; a server whose certificate
does not match is refused. Tokens are compared in constant time.
"""

from __future__ import annotations

import hmac
import ssl
from pathlib import Path

from robopocket_ros.dataset.errors import DatasetError

MIN_TOKEN_CHARS = 16
"""Shortest token accepted from a file (``robopocket pair``'s are 32 URL-safe characters)."""
SCHEME = 'Bearer '


def read_token_file(path: str | Path) -> str:
    """The token in ``path`` (its first line, stripped); DatasetError naming the file if it
    cannot be read or is too short."""
    file = Path(path).expanduser()
    try:
        lines = file.read_text(encoding='utf8').splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f'cannot read the token file {file}: {exc}') from exc
    token = lines[0].strip() if lines else ''
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
        raise DatasetError(f'the token file {file} must hold one token of at least '
                           f'{MIN_TOKEN_CHARS} characters without spaces on its first line')
    return token


def authorization(token: str) -> str:
    """The ``Authorization`` header value that carries ``token``."""
    return SCHEME + token


def authorized(header: str | None, token: str | None) -> bool:
    """Whether a request's ``Authorization`` header carries ``token`` (always, when the
    server has none)."""
    if token is None:
        return True
    if header is None or not header.startswith(SCHEME):
        return False
    return hmac.compare_digest(header[len(SCHEME):].encode(), token.encode())


def server_tls(cert: str, key: str) -> ssl.SSLContext:
    """The episode server's TLS context from a certificate and its key."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(str(Path(cert).expanduser()), str(Path(key).expanduser()))
    except (OSError, ssl.SSLError) as exc:
        raise DatasetError(f'cannot load the episode server certificate {cert} with key '
                           f'{key}: {exc}') from exc
    return context


def client_tls(ca_file: str) -> ssl.SSLContext:
    """The mirror's TLS context: trust exactly the server certificate in ``ca_file`` (a
    self-signed one from ``robopocket cert``), with host name checking."""
    try:
        return ssl.create_default_context(cafile=str(Path(ca_file).expanduser()))
    except (OSError, ssl.SSLError) as exc:
        raise DatasetError(f'cannot load the certificate to trust {ca_file}: {exc}') from exc
