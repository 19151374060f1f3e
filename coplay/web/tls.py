"""A self-signed certificate for ``coplay serve --tls``: a phone's tilt (DeviceOrientation) needs HTTPS.

The browser warns once about a certificate it does not know; the person accepts it for this server. An operator
with a certificate of their own gives it with ``--cert`` and ``--key``.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import socket
from pathlib import Path

DAYS = 30


def self_signed(folder: Path, hosts: list[str]) -> tuple[Path, Path]:
    """``cert.pem`` and ``key.pem`` (0600) in ``folder``, valid for ``hosts`` (names or IPs); their paths.

    The pair already there is kept while it covers ``hosts`` for another day, so that a phone which accepted the
    certificate once is not asked again each time the server restarts.
    """
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    if _still_good(cert_path, key_path, hosts):
        return cert_path, key_path
    return _make(folder, hosts)


def _still_good(cert_path: Path, key_path: Path, hosts: list[str]) -> bool:
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except (OSError, ValueError, x509.ExtensionNotFound):
        return False
    covered = {str(n) for n in names.get_values_for_type(x509.DNSName)}
    covered |= {str(n) for n in names.get_values_for_type(x509.IPAddress)}
    fresh = cert.not_valid_after_utc > datetime.datetime.now(datetime.UTC) + datetime.timedelta(days=1)
    return fresh and set(hosts) <= covered and pair_problem(cert_path, key_path) is None


def pair_problem(cert_path: Path, key_path: Path) -> str | None:
    """Why ``cert_path`` and ``key_path`` cannot serve TLS together (TLS loads them so), or None when they can:
    a pair rewritten by halves, or an operator's two files that do not belong together."""
    import ssl

    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(cert_path, key_path)
    except ssl.SSLError as error:
        return "the key is not the certificate's" if "KEY_VALUES_MISMATCH" in str(error) else str(error)
    except OSError as error:
        return str(error)
    return None


def check_pair(cert_path: Path, key_path: Path) -> None:
    """An operator's ``--cert`` and ``--key``: ConfigError unless they load and belong together."""
    from coplay.core.errors import ConfigError

    why = pair_problem(cert_path, key_path)
    if why is not None:
        raise ConfigError(f"--cert {cert_path} and --key {key_path}: {why}")


def _make(folder: Path, hosts: list[str]) -> tuple[Path, Path]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    names: list[x509.GeneralName] = []
    for host in dict.fromkeys([*hosts, "localhost", "127.0.0.1", socket.gethostname()]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "coplay serve")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=DAYS))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # os.open's mode applies to a new file only: a key rewritten over a 0644 one stays private
    with os.fdopen(fd, "wb") as out:
        out.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption()))  # fmt: skip
    return cert_path, key_path
