"""A throwaway fleet certificate authority and one certificate per process (pyca ``cryptography``).

Every certificate's subject common name (CN) is the *principal* the router's ACL knows it by:
``map-service``, ``coordinator``, ``operator.<name>``, ``planner.<uav>``, ``vehicle.<uav>``,
``router.<name>``. Each certificate also carries the DNS names ``localhost`` and its CN and the
IP address 127.0.0.1 as subject alternative names, so a TLS client that checks the server's name
(``verify_name_on_connect``) accepts a router on the loopback address.

Keys are ECDSA P-256 (small, fast handshakes). Private key files are written mode 0600.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

DEFAULT_VALIDITY = datetime.timedelta(days=365)


@dataclass(frozen=True)
class CertFiles:
    """A principal's certificate and private key (PEM files)."""

    principal: str
    cert: Path
    key: Path


@dataclass(frozen=True)
class Authority:
    """The fleet CA: its certificate (shared with everyone) and its key (kept by the issuer)."""

    cert: Path
    key: Path

    def load(self) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        cert = x509.load_pem_x509_certificate(self.cert.read_bytes())
        key = serialization.load_pem_private_key(self.key.read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        return cert, key


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(pem)


def _name(common_name: str) -> x509.Name:
    return x509.Name([
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, "uav-fleet-planner"),
        x509.NameAttribute(NameOID.COMMON_NAME, common_name),
    ])


def create_authority(directory: Path, name: str = "fleet-ca",
                     validity: datetime.timedelta = DEFAULT_VALIDITY,
                     now: datetime.datetime | None = None) -> Authority:
    """Create a new CA in ``directory`` (``ca.pem``, ``ca.key``), replacing any old one."""
    directory.mkdir(parents=True, exist_ok=True)
    start = (now or datetime.datetime.now(datetime.UTC)) - datetime.timedelta(minutes=5)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name)).issuer_name(_name(name))
        .public_key(key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(start + validity)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
            key_encipherment=False, data_encipherment=False, key_agreement=False,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    authority = Authority(directory / "ca.pem", directory / "ca.key")
    authority.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(authority.key, key)
    return authority


def issue(authority: Authority, principal: str, directory: Path,
          validity: datetime.timedelta = DEFAULT_VALIDITY,
          now: datetime.datetime | None = None, hosts: Iterable[str] = ()) -> CertFiles:
    """Issue a certificate with CN ``principal`` into ``directory/<principal>.{pem,key}``.

    It is valid for both TLS ends (server and client auth): a router listens with it and
    connects to its mesh peers with it; every other process connects with it.
    """
    ca_cert, ca_key = authority.load()
    directory.mkdir(parents=True, exist_ok=True)
    start = (now or datetime.datetime.now(datetime.UTC)) - datetime.timedelta(minutes=5)
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.DNSName(principal),
                                    x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for host in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(principal)).issuer_name(ca_cert.subject)
        .public_key(key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(start + validity)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                              ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    files = CertFiles(principal, directory / f"{principal}.pem", directory / f"{principal}.key")
    files.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(files.key, key)
    return files


def common_name(cert_path: Path) -> str:
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    values = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(values[0].value) if values else ""
