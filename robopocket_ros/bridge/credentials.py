"""Per-device credentials: one token per phone, revocable alone.

The credentials file (``bridge.credentials``, YAML) maps each device name to who holds it
and a salted HMAC-SHA256 of its token; the token itself is never stored. ``robopocket pair
--device NAME --user U --credentials FILE`` issues (or rotates) a device's token and
prints its link; ``robopocket pair --revoke NAME --credentials FILE`` removes it. The bridge
looks at the file's modification time every :data:`RELOAD_PERIOD_S` and reloads it; a device
whose credential was revoked or rotated has its live session closed (4013).

Tokens are 128-bit random (``secrets``), so a fast salted hash is enough (slow password
hashes guard guessable secrets); comparison is constant-time. A device with a credential
is heard only with its own token, never the shared ``bridge.token``: a holder of one
phone's credential, or of the shared token, cannot take a credentialed phone's name.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robopocket_ros.bridge.errors import BridgeError
from robopocket_ros.util.atomic import write_atomic
from robopocket_ros.wire.topics import DEVICE_NAME_PATTERN

RELOAD_PERIOD_S = 0.5
"""How often the bridge looks for a changed credentials file."""
TOKEN_BYTES = 16
MAX_FILE_BYTES = 4 << 20
"""A credentials file larger than this is refused (a lab has hundreds of phones, not more)."""


@dataclass(frozen=True)
class Credential:
    """One device's credential: who holds it, the salt and the token's salted digest."""

    user: str
    salt: str
    digest: str
    issued: str

    def matches(self, token: str) -> bool:
        """Whether ``token`` is this credential's token (constant-time)."""
        return hmac.compare_digest(_digest(self.salt, token), self.digest)


def _digest(salt: str, token: str) -> str:
    return hmac.new(bytes.fromhex(salt), token.encode(), hashlib.sha256).hexdigest()


def _parse(text: str, path: Path) -> dict[str, Credential]:
    try:
        doc = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise BridgeError(f'{path} is not YAML: {exc}') from exc
    devices = doc.get('devices') if isinstance(doc, dict) else None
    if not isinstance(devices, dict):
        raise BridgeError(f'{path} must hold a map `devices: {{NAME: {{user, salt, digest, '
                          'issued}}}}` (robopocket pair --device NAME writes it)')
    out = {}
    for name, entry in devices.items():
        try:
            out[str(name)] = Credential(str(entry['user']), str(entry['salt']),
                                        str(entry['digest']), str(entry['issued']))
            bytes.fromhex(out[str(name)].salt)
        except (KeyError, TypeError, ValueError) as exc:
            raise BridgeError(f'{path}: the credential of {name!r} is malformed ({exc!r})') \
                from exc
    return out


class CredentialStore:
    """The credentials file as the bridge and ``robopocket pair`` see it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()
        self._stamp: tuple[int, int] | None = None
        self.devices: dict[str, Credential] = {}
        """The credentials in force (device name → credential)."""

    def load(self) -> None:
        """Read the file (a missing file is no credentials yet); BridgeError if unusable."""
        try:
            stat = self.path.stat()
        except FileNotFoundError:
            self._stamp, self.devices = None, {}
            return
        except OSError as exc:
            raise BridgeError(f'cannot read the credentials file {self.path}: {exc}') from exc
        if stat.st_size > MAX_FILE_BYTES:
            raise BridgeError(f'{self.path} is larger than {MAX_FILE_BYTES} bytes')
        try:
            text = self.path.read_text(encoding='utf8')
        except (OSError, UnicodeDecodeError) as exc:
            raise BridgeError(f'cannot read the credentials file {self.path}: {exc}') from exc
        self.devices = _parse(text, self.path)
        self._stamp = (stat.st_mtime_ns, stat.st_size)

    def reload(self) -> set[str]:
        """Reload if the file changed; the devices whose credential went or changed (their
        sessions must end). A file that became unusable keeps the credentials in force and
        raises BridgeError."""
        try:
            stat = self.path.stat()
            stamp: tuple[int, int] | None = (stat.st_mtime_ns, stat.st_size)
        except FileNotFoundError:
            stamp = None
        except OSError as exc:
            raise BridgeError(f'cannot read the credentials file {self.path}: {exc}') from exc
        if stamp == self._stamp:
            return set()
        before = self.devices
        self.load()
        return {name for name, old in before.items() if self.devices.get(name) != old}

    def has(self, device: str) -> bool:
        """Whether ``device`` has a credential (then only its own token opens a session)."""
        return device in self.devices

    def check(self, device: str, token: str) -> bool:
        """Whether ``token`` is ``device``'s token."""
        credential = self.devices.get(device)
        return credential is not None and credential.matches(token)

    def issue(self, device: str, user: str) -> str:
        """A new token for ``device`` (replacing its old one), written to the file; returns
        the token, which is not kept."""
        if not DEVICE_NAME_PATTERN.fullmatch(device):
            raise BridgeError(f'device name {device!r} must match {DEVICE_NAME_PATTERN.pattern}')
        self.load()
        token = secrets.token_urlsafe(TOKEN_BYTES)
        salt = secrets.token_hex(16)
        self.devices = {**self.devices, device: Credential(
            user, salt, _digest(salt, token), time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()))}
        self._write()
        return token

    def revoke(self, device: str) -> bool:
        """Remove ``device``'s credential; whether it had one."""
        self.load()
        if device not in self.devices:
            return False
        self.devices = {k: v for k, v in self.devices.items() if k != device}
        self._write()
        return True

    def _write(self) -> None:
        doc: dict[str, Any] = {'devices': {name: {'user': c.user, 'salt': c.salt,
                                                  'digest': c.digest, 'issued': c.issued}
                                           for name, c in sorted(self.devices.items())}}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, yaml.safe_dump(doc, sort_keys=True))
        os.chmod(self.path, 0o600)
