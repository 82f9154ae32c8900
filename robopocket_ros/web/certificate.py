"""A self-signed certificate for a bridge on the lab network (``robopocket cert``).

Browsers grant camera, WebXR and Bluetooth only to a secure context, so a phone must load
the web phone over https from the bridge's LAN address. The certificate names that address
(subjectAltName) and is its own CA (basicConstraints CA:TRUE), so a phone can install it as
a trusted CA once instead of clicking through a warning on every visit.
"""

from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from robopocket_ros.util.atomic import write_atomic
from robopocket_ros.web.errors import CertificateError

CERT_NAME = 'robopocket-cert.pem'
KEY_NAME = 'robopocket-key.pem'
MAX_HOST_NAME = 253
"""The longest DNS name (RFC 1035); the certificate's common name keeps its first 64."""



@dataclass(frozen=True)
class CertificateFiles:
    """Where the certificate and its key were written, and the certificate's fingerprint."""

    cert: Path
    key: Path
    sha256: str


def _subject_alt_names(hosts: list[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            if (not host or len(host) > MAX_HOST_NAME
                    or any(c.isspace() or c in '/:@' for c in host)):
                raise CertificateError(f'{host!r} is neither an IP address nor a host '
                                       'name') from None
            names.append(x509.DNSName(host))
    return names


def write_certificate(out: Path, hosts: list[str], days: int = 825,
                      overwrite: bool = False) -> CertificateFiles:
    """Write ``out/robopocket-cert.pem`` and ``out/robopocket-key.pem`` (mode 0600) for
    ``hosts`` (IP addresses or names; the first is the common name). An ECDSA P-256 key;
    825 days is the longest validity Apple devices accept."""
    if not hosts:
        raise CertificateError('name at least one host (the IP address phones use)')
    if not 1 <= days <= 825:
        raise CertificateError(f'days must be 1 … 825 (phones refuse longer), not {days}')
    cert_path, key_path = out / CERT_NAME, out / KEY_NAME
    if not overwrite:
        for path in (cert_path, key_path):
            if path.exists():
                raise CertificateError(f'{path} exists: pass --force to replace it')
    alt_names = x509.SubjectAlternativeName(_subject_alt_names(hosts))
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, hosts[0][:64]),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, 'RoboPocket bridge')])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(alt_names, critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True,
                content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, encipher_only=False, decipher_only=False),
                critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]),
                           critical=False)
            .sign(key, hashes.SHA256()))
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(key_path, key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()))
        key_path.chmod(0o600)
        write_atomic(cert_path, cert.public_bytes(serialization.Encoding.PEM))
        cert_path.chmod(0o644)
    except OSError as exc:
        raise CertificateError(f'cannot write the certificate into {out}: '
                               f'{exc.strerror or exc}') from exc
    fingerprint = cert.fingerprint(hashes.SHA256()).hex(':').upper()
    return CertificateFiles(cert_path, key_path, fingerprint)
