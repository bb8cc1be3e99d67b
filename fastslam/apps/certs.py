"""`fastslam certs`: a test certificate authority and certificates for trying TLS out.

Production brings its own certificates; these are for a trial on one machine or a lab:
- `ca.pem` (+ `ca-key.pem`, kept to sign more later): a self-signed CA, valid 10 years;
- `router.pem` + `router-key.pem`: the router's server certificate, for `localhost`,
  127.0.0.1 and any `--hosts` (DNS names or IP addresses);
- `<id>.pem` + `<id>-key.pem` per identity (`cloud`, and each robot id): a client
  certificate whose common name is the identity. The router's access control
  (`router_config/secured_tls.json5`) matches subjects by that common name.

Keys are ECDSA P-256 in PKCS#8 PEM, which rustls (Zenoh's TLS) reads; private keys are
written readable by their owner only.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fastslam.net.keys import check_name

CLOUD = "cloud"
VALID_DAYS = 3650


@dataclass(frozen=True)
class Issued:
    """What `make_certs` wrote: the CA, the router's pair and each identity's pair."""

    ca: Path
    router: tuple[Path, Path]
    identities: dict[str, tuple[Path, Path]]


def make_certs(out: Path, robots: tuple[str, ...] = (), hosts: tuple[str, ...] = ()) -> Issued:
    """Write a test CA, the router's certificate and one client certificate per identity
    (`cloud` and each robot id) into `out`."""
    for robot in robots:
        check_name(robot)
        if robot == CLOUD:
            raise ValueError(f"{CLOUD!r} is the cloud's identity, not a robot id")
    out.mkdir(parents=True, exist_ok=True)
    ca_key = _key()
    ca_name = _name("fastslam test CA")
    ca = (
        _builder(ca_name, ca_name, ca_key)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    _write(out / "ca.pem", out / "ca-key.pem", ca, ca_key)

    names = ["localhost", *hosts]
    alt: list[x509.GeneralName] = [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for host in names:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    router = _leaf(ca, ca_key, "router", ExtendedKeyUsageOID.SERVER_AUTH, alt)
    router_paths = _write(out / "router.pem", out / "router-key.pem", *router)

    identities = {}
    for ident in (CLOUD, *robots):
        pair = _leaf(ca, ca_key, ident, ExtendedKeyUsageOID.CLIENT_AUTH, None)
        identities[ident] = _write(out / f"{ident}.pem", out / f"{ident}-key.pem", *pair)
    return Issued(out / "ca.pem", router_paths, identities)


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fastslam-cloud (test)"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _builder(subject: x509.Name, issuer: x509.Name, key) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))  # clocks a little apart
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
    )


def _leaf(ca: x509.Certificate, ca_key, common_name: str, usage, alt):
    key = _key()
    builder = (
        _builder(_name(common_name), ca.subject, key)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
    )
    if alt is not None:
        builder = builder.add_extension(x509.SubjectAlternativeName(alt), critical=False)
    return builder.sign(ca_key, hashes.SHA256()), key


def _write(cert_path: Path, key_path: Path, cert: x509.Certificate, key) -> tuple[Path, Path]:
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    return cert_path, key_path
