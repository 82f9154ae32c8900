"""The bridge serves the web phone over plain HTTP and HTTPS beside the protocol; the
``robopocket pair`` link and the ``robopocket cert`` certificate."""

from __future__ import annotations

import asyncio
import ssl
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import pytest
import websockets
from bridge_rig import TOKEN, phone, running_bridge
from conftest import free_port
from cryptography import x509
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from robopocket_ros.protocol import errors as codes
from robopocket_ros.web import WebSite, phone_url
from robopocket_ros.web.certificate import write_certificate
from robopocket_ros.web.errors import CertificateError, PairingError
from robopocket_ros.web.pairing import bridge_address_from_params

STATIC = Path(__file__).resolve().parent.parent / 'robopocket_ros' / 'web' / 'static'


def _get(url: str, context: ssl.SSLContext | None = None) -> tuple[int, dict[str, str], bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5, context=context) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def test_the_packaged_site_is_every_static_file_and_the_page_at_root() -> None:
    site = WebSite.packaged()
    names = {p.name for p in STATIC.iterdir()}
    assert {'index.html', 'app.js', 'msgpack.js'} <= names
    for name in names:
        file = site.lookup('/' + name)
        assert file is not None and file.body == (STATIC / name).read_bytes(), name
    index = site.lookup('/')
    assert index is not None and index.content_type.startswith('text/html')
    assert site.lookup('/?device=a#token=b') == index
    for missing in ('/../setup.py', '/static/app.js', '//etc/passwd', '/index.html/', ''):
        assert site.lookup(missing) is None, missing


def test_bridge_serves_the_page_and_its_files_over_http(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port) as bridge:
        assert bridge.server.page_url == f'http://127.0.0.1:{port}/'
        status, headers, body = _get(f'http://127.0.0.1:{port}/?device=web_phone')
        assert status == 200 and body == (STATIC / 'index.html').read_bytes()
        assert headers['Content-Type'] == 'text/html; charset=utf-8'
        assert "script-src 'self'" in headers['Content-Security-Policy']
        assert headers['X-Content-Type-Options'] == 'nosniff'
        status, headers, body = _get(f'http://127.0.0.1:{port}/app.js')
        assert status == 200 and body == (STATIC / 'app.js').read_bytes()
        assert headers['Content-Type'].startswith('text/javascript')
        for path in ('/nope.js', '/..%2fsetup.py', '/v2'):
            assert _get(f'http://127.0.0.1:{port}{path}')[0] == 404, path
        # The protocol is where it was: /v1 serves phones, another upgrade path is 4004.
        async def sessions() -> int | None:
            client = phone(port)
            await client.connect()
            await client.close()
            async with websockets.connect(f'ws://127.0.0.1:{port}/', open_timeout=5) as ws:
                with pytest.raises(websockets.ConnectionClosed):
                    await asyncio.wait_for(ws.recv(), 5)
                return ws.close_code
        assert asyncio.run(sessions()) == codes.CLOSE_BAD_PATH


def test_a_bridge_told_not_to_serve_the_page_answers_404(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port, web=False) as bridge:
        assert bridge.server.page_url is None
        assert _get(f'http://127.0.0.1:{port}/')[0] == 404


def test_a_robopocket_cert_certificate_serves_the_page_over_https(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    files = write_certificate(tmp_path, ['127.0.0.1', 'bridge.local'])
    assert files.key.stat().st_mode & 0o777 == 0o600
    cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
    constraints = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
    assert constraints.ca                               # a phone can trust it as a CA
    port = free_port()
    with running_bridge(ros_context, executor, port, tls_cert=str(files.cert),
                        tls_key=str(files.key)) as bridge:
        assert bridge.server.page_url == f'https://127.0.0.1:{port}/'
        trusting = ssl.create_default_context(cafile=str(files.cert))
        status, _, body = _get(f'https://127.0.0.1:{port}/', trusting)
        assert status == 200 and body == (STATIC / 'index.html').read_bytes()
        with pytest.raises(urllib.error.URLError, match='CERTIFICATE_VERIFY_FAILED'):
            _get(f'https://127.0.0.1:{port}/', ssl.create_default_context())
    with pytest.raises(CertificateError, match='exists'):
        write_certificate(tmp_path, ['127.0.0.1'])
    with pytest.raises(CertificateError, match='825'):
        write_certificate(tmp_path / 'long', ['127.0.0.1'], days=3650)
    with pytest.raises(CertificateError, match='neither'):
        write_certificate(tmp_path / 'bad', ['http://x'])


def test_phone_url_keeps_the_token_in_the_fragment() -> None:
    url = phone_url('10.0.0.5', 8765, 'a+b/c d', device='pocket_left', user='ana',
                    task='fold the towel')
    parts = urlsplit(url)
    assert (parts.scheme, parts.netloc, parts.path) == ('https', '10.0.0.5:8765', '/')
    assert parse_qs(parts.query) == {'device': ['pocket_left'], 'user': ['ana'],
                                     'task': ['fold the towel']}
    assert 'token' not in parts.query and unquote(parts.fragment) == 'token=a+b/c d'
    assert phone_url('fe80::1', 80, 't', tls=False, synthetic=True) == \
        'http://[fe80::1]:80/?pose=synthetic#token=t'


def _robopocket(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-c', 'from robopocket_ros.cli import main; main()',
                           *args], capture_output=True, text=True, timeout=60)


def test_robopocket_pair_prints_the_link_and_a_qr_code(tmp_path: Path) -> None:
    params = tmp_path / 'bridge.yaml'
    params.write_text('phone_bridge:\n  ros__parameters:\n    bridge:\n'
                      f'      token: {TOKEN}\n      port: 9001\n      tls_cert: /c.pem\n')
    out = _robopocket('pair', '--params', str(params), '--host', '10.1.2.3',
                      '--device', 'pocket_left')
    assert out.returncode == 0, out.stderr
    link, *qr = out.stdout.splitlines()
    assert link == f'https://10.1.2.3:9001/?device=pocket_left#token={TOKEN}'
    assert len(qr) > 10 and all('█' in row or '▀' in row for row in qr)
    missing = _robopocket('pair', '--host', '10.1.2.3')
    assert missing.returncode == 2 and '--token' in missing.stderr
    params.write_text("phone_bridge:\n  ros__parameters:\n    bridge:\n      token: ''\n")
    with pytest.raises(PairingError, match='random'):
        bridge_address_from_params(params)
    plain = _robopocket('pair', '--token', 't', '--host', '127.0.0.1', '--http', '--no-qr')
    assert plain.stdout == 'http://127.0.0.1:8765/#token=t\n'


def test_robopocket_cert_writes_files_and_says_how_to_trust_them(tmp_path: Path) -> None:
    out = _robopocket('cert', '--host', '192.168.1.20', '--out', str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert 'bridge.tls_cert:=' in out.stdout and 'fingerprint' in out.stdout
    cert = x509.load_pem_x509_certificate((tmp_path / 'robopocket-cert.pem').read_bytes())
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ['192.168.1.20']
    again = _robopocket('cert', '--host', '192.168.1.20', '--out', str(tmp_path))
    assert again.returncode == 2 and '--force' in again.stderr
