"""Test-grade X.509 material for ``transport.security = "tls"``: a CA and one certificate per identity.

Uses the ``cryptography`` package (imported here only, when a TLS run needs fresh certificates).
Keys are ECDSA P-256; certificates are valid from 5 minutes ago for ``days`` days; each leaf has
CN = the identity (node name, "orchestrator"), is usable as TLS server and client (mTLS), and lists
``hosts`` (IP addresses or DNS names; loopback by default) as subject alternative names. Zenoh
verifies the chain against the run's CA and the access control matches the CN.

For production robots use certificates from your own PKI (``transport.security_dir``).
"""

from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from typing import Iterable

from controller.errors import ConfigError


@dataclass(frozen=True)
class Issued:
    """PEM bytes of one certificate and its private key."""

    cert_pem: bytes
    key_pem: bytes


def cryptography_available() -> bool:
    """Whether the optional ``cryptography`` package (extra ``security``) is installed, without importing it."""
    import importlib.util

    return importlib.util.find_spec("cryptography") is not None


def _crypto():  # type: ignore[no-untyped-def]
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise ConfigError("transport.security", "tls", "needs the 'cryptography' package to generate certificates "
                          "(pip install cryptography), or certificates of your own in transport.security_dir") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


class CertificateAuthority:
    """A self-signed CA that issues leaf certificates (``issue``)."""

    def __init__(self, common_name: str = "tarc-hil run CA", days: int = 7) -> None:
        x509, hashes, serialization, ec, _, NameOID = _crypto()
        self.days = days
        self._key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
        now = datetime.datetime.now(datetime.timezone.utc)
        self._cert = (
            x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(self._key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(self._key, hashes.SHA256())
        )
        self.cert_pem: bytes = self._cert.public_bytes(serialization.Encoding.PEM)

    def issue(self, common_name: str, hosts: Iterable[str] = ("127.0.0.1", "::1", "localhost")) -> Issued:
        """A leaf certificate for ``common_name`` signed by this CA (server and client use)."""
        x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID = _crypto()
        key = ec.generate_private_key(ec.SECP256R1())
        san: list[x509.GeneralName] = []
        for h in hosts:
            try:
                san.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                san.append(x509.DNSName(h))
        now = datetime.datetime.now(datetime.timezone.utc)
        builder = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(self._cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=self.days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
        )
        if san:
            builder = builder.add_extension(x509.SubjectAlternativeName(san), critical=False)
        cert = builder.sign(self._key, hashes.SHA256())
        key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
        return Issued(cert.public_bytes(serialization.Encoding.PEM), key_pem)


def common_name_of(cert_pem: bytes) -> str:
    """The subject CN of a PEM certificate (ConfigError if it has none)."""
    x509, _, _, _, _, NameOID = _crypto()
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
    except ValueError as exc:
        raise ConfigError("certificate", "<pem>", f"must be a PEM X.509 certificate ({exc})") from None
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not cns:
        raise ConfigError("certificate", cert.subject.rfc4514_string(), "must have a common name (CN)")
    return str(cns[0].value)


def validity_problem(cert_pem: bytes, now: datetime.datetime | None = None) -> str | None:
    """Why a PEM certificate is not valid at ``now`` (default: this host's clock) — expired, or not valid
    yet (another host's clock ahead of this one's) — or None when it is (or it is no PEM certificate:
    Zenoh judges that)."""
    x509 = _crypto()[0]
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
    except ValueError:
        return None
    at = now or datetime.datetime.now(datetime.timezone.utc)
    after, before = cert.not_valid_after_utc, cert.not_valid_before_utc
    if at > after:
        return f"expired on {after:%Y-%m-%d %H:%M:%S} UTC (this host's clock: {at:%Y-%m-%d %H:%M:%S} UTC)"
    if at < before:
        return (f"is not valid before {before:%Y-%m-%d %H:%M:%S} UTC (this host's clock: {at:%Y-%m-%d %H:%M:%S} UTC, "
                "behind the clock of the host that made it?)")
    return None
