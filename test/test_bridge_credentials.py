"""Per-device credentials on a real bridge node and real WebSockets: each phone its own
token, revoked alone; ``robopocket pair`` issues, rotates and revokes them."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest
from bridge_rig import TOKEN, phone, running_bridge
from conftest import free_port

from robopocket_ros.bridge.credentials import CredentialStore
from robopocket_ros.bridge.errors import BridgeError
from robopocket_ros.phone import PhoneClientError
from robopocket_ros.protocol import errors as codes

PAIR = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()', 'pair']


@pytest.fixture
def port() -> int:
    return free_port()


async def _refused(port: int, device: str, token: str) -> int | None:
    with pytest.raises(PhoneClientError) as err:
        await phone(port, device, token).connect()
    return err.value.code


def test_a_device_with_a_credential_opens_a_session_with_its_own_token_only(
        tmp_path: Path, ros_context, executor, port) -> None:
    store = CredentialStore(tmp_path / 'credentials.yaml')
    left = store.issue('pocket_left', 'ana')
    with running_bridge(ros_context, executor, port, credentials=str(store.path)):
        async def go() -> tuple[int | None, int | None, bool, bool]:
            shared = await _refused(port, 'pocket_left', TOKEN)      # its name is bound
            wrong = await _refused(port, 'pocket_left', 'x' * 22)
            async with phone(port, 'pocket_left', left) as own, \
                    phone(port, 'pocket_right', TOKEN) as other:     # no credential: shared
                return shared, wrong, own.connected, other.connected
        assert asyncio.run(go()) == (codes.CLOSE_BAD_TOKEN, codes.CLOSE_BAD_TOKEN, True, True)


def test_a_revoked_device_is_closed_and_kept_out_and_the_others_go_on(
        tmp_path: Path, ros_context, executor, port) -> None:
    store = CredentialStore(tmp_path / 'credentials.yaml')
    left, right = store.issue('pocket_left', 'ana'), store.issue('pocket_right', 'ben')
    with running_bridge(ros_context, executor, port, credentials=str(store.path)):
        async def go() -> tuple[int | None, int | None, bool]:
            async with phone(port, 'pocket_left', left) as gone, \
                    phone(port, 'pocket_right', right) as stays:
                assert CredentialStore(store.path).revoke('pocket_left')
                closed = await gone.wait_closed(timeout=10.0)
                again = await _refused(port, 'pocket_left', left)
                await asyncio.sleep(1.0)
                return closed, again, stays.connected
        assert asyncio.run(go()) == (codes.CLOSE_REVOKED, codes.CLOSE_BAD_TOKEN, True)


def test_a_rotated_token_replaces_the_old_one_and_a_broken_file_changes_nothing(
        tmp_path: Path, ros_context, executor, port) -> None:
    store = CredentialStore(tmp_path / 'credentials.yaml')
    old = store.issue('pocket_left', 'ana')
    with running_bridge(ros_context, executor, port, credentials=str(store.path)):
        async def go() -> tuple[int | None, int | None, bool, bool]:
            async with phone(port, 'pocket_left', old) as first:
                new = CredentialStore(store.path).issue('pocket_left', 'ana')
                closed = await first.wait_closed(timeout=10.0)
            refused = await _refused(port, 'pocket_left', old)
            async with phone(port, 'pocket_left', new) as second:
                ok = second.connected
            store.path.write_text('devices: [not, a, map]\n', encoding='utf8')
            await asyncio.sleep(1.5)                    # the bridge keeps what it had
            async with phone(port, 'pocket_left', new) as third:
                return closed, refused, ok, third.connected
        assert asyncio.run(go()) == (codes.CLOSE_REVOKED, codes.CLOSE_BAD_TOKEN, True, True)


def test_an_unusable_credentials_file_stops_the_bridge_at_start(tmp_path: Path) -> None:
    path = tmp_path / 'credentials.yaml'
    path.write_text('devices:\n  pocket_left: {user: ana}\n', encoding='utf8')
    with pytest.raises(BridgeError, match='malformed'):
        CredentialStore(path).load()
    assert CredentialStore(tmp_path / 'missing.yaml').reload() == set()   # none yet: none


def test_pair_issues_rotates_and_revokes_and_says_so_in_one_line(tmp_path: Path,
                                                                  ros_context, executor,
                                                                  port) -> None:
    creds = tmp_path / 'credentials.yaml'
    base = [*PAIR, '--credentials', str(creds), '--host', '127.0.0.1', '--port', str(port),
            '--http', '--no-qr']
    issued = subprocess.run([*base, '--device', 'pocket_left', '--user', 'ana'],
                            capture_output=True, text=True, timeout=60)
    assert issued.returncode == 0, issued.stderr
    link = issued.stdout.strip()
    token = parse_qs(urlsplit(link).fragment)['token'][0]
    assert token not in creds.read_text(encoding='utf8')          # only its digest is kept
    assert 'a token it had before opens no session now' in issued.stderr
    store = CredentialStore(creds)
    store.load()
    assert store.check('pocket_left', token) and store.devices['pocket_left'].user == 'ana'
    with running_bridge(ros_context, executor, port, credentials=str(creds)):
        async def go() -> bool:
            async with phone(port, 'pocket_left', token) as p:
                return p.connected
        assert asyncio.run(go())
    revoked = subprocess.run([*base, '--revoke', 'pocket_left'], capture_output=True,
                             text=True, timeout=60)
    assert revoked.returncode == 0 and 'revoked' in revoked.stdout
    again = subprocess.run([*base, '--revoke', 'pocket_left'], capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert 'no credential' in again.stderr and 'Traceback' not in again.stderr
