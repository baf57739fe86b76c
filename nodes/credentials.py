"""A secured session's credentials: a throw-away certificate authority, a certificate and key per
node for mutual TLS, and Zenoh's user-password dictionary, in one directory.

The layout (`fesloop keys DIR` writes it, `fesloop.nodes.bus.zenoh_config` reads it)::

    ca.pem              the CA's certificate: every node trusts it and nothing else
    <name>.pem          a node's certificate, common name = the node's name (what the
                        access-control subjects name), signed by the CA, for 127.0.0.1,
                        ::1 and localhost (and any --host), both server and client use
    <name>.key          its private key (PKCS #8 PEM, mode 0600)
    passwords.txt       Zenoh's usrpwd dictionary, one ``name:password`` line a node (mode 0600)

The CA's private key is never written: once the directory is made, nobody (us included) can sign
another certificate that the nodes trust. To add a node, make a new directory. The keys are
ECDSA P-256 (what rustls, Zenoh's TLS, accepts everywhere); everything is made by
`cryptography`, nothing here is cryptography of our own.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from fesloop.errors import UserError

__all__ = ["IDENTITIES", "HUB_IDENTITY", "Credentials", "credentials_of", "make_keys", "has_keys",
           "PASSWORDS_FILE", "CA_FILE", "check_valid"]

IDENTITIES = ("plant", "controller", "stimulator", "recorder", "operator", "replayer", "viewer")
"""Whom `fesloop keys` makes credentials for: the loop's nodes, the operator (e-stop, swap) and
`fesloop replay` (only under replay/: `fesloop.nodes.access_control`)."""
HUB_IDENTITY = "operator"
"""Whose credentials the launcher's own session (the hub) uses: it acts for the person running it."""
CA_FILE = "ca.pem"
PASSWORDS_FILE = "passwords.txt"
DEFAULT_DAYS = 30  # throw-away: a forgotten directory stops working by itself
LOOPBACK = ("127.0.0.1", "::1", "localhost")


@dataclass(frozen=True)
class Credentials:
    """One identity's files in a keys directory, and its password."""

    name: str
    ca: Path
    certificate: Path
    private_key: Path
    passwords: Path
    password: str


def has_keys(directory: str | Path) -> bool:
    """Whether `directory` holds a keys directory's CA certificate (made by `make_keys`)."""
    return (Path(directory) / CA_FILE).is_file()


def check_valid(directory: str | Path) -> None:
    """`UserError` if the CA certificate in `directory` has expired or is not valid yet: the nodes
    would refuse each other's links, and the session would only time out waiting for them."""
    from cryptography import x509

    path = Path(directory) / CA_FILE
    try:
        certificate = x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as error:
        raise UserError(f"{path}: not a PEM certificate ({error})") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    if not certificate.not_valid_before_utc <= now <= certificate.not_valid_after_utc:
        raise UserError(f"{path}: valid from {certificate.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                        f"{certificate.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now; make new keys "
                        "(`fesloop keys DIR`, or remove the directory and `fesloop run` makes throw-away ones)")


def credentials_of(directory: str | Path, name: str) -> Credentials:
    """`name`'s credentials in `directory`; `UserError` naming the missing file otherwise."""
    directory = Path(directory)
    files = [directory / CA_FILE, directory / f"{name}.pem", directory / f"{name}.key", directory / PASSWORDS_FILE]
    for path in files:
        if not path.is_file():
            raise UserError(f"{path}: not found: {name} needs it for a secured session "
                            f"(make a keys directory with `fesloop keys {directory}`)")
    try:
        password = _passwords(files[3]).get(name)
    except (OSError, UnicodeDecodeError) as error:
        raise UserError(f"{files[3]}: cannot read the passwords ({error})") from None
    if password is None:
        raise UserError(f"{files[3]}: no password for {name!r} (expected a line '{name}:PASSWORD')")
    return Credentials(name, *files, password)


def _passwords(path: Path) -> dict[str, str]:
    entries = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        user, colon, password = line.strip().partition(":")
        if colon and user and password:
            entries[user] = password
    return entries


def make_keys(directory: str | Path, names=IDENTITIES, hosts=(), days: int = DEFAULT_DAYS) -> list[Path]:
    """Make a keys directory (see the module docstring) for `names`, their certificates valid for
    loopback and `hosts` (DNS names or IP addresses) for `days`; returns the files written.
    `UserError` if `directory` already holds keys (they are never overwritten) or a name is not
    a plain word."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    directory = Path(directory)
    if has_keys(directory):
        raise UserError(f"{directory}: already holds keys ({CA_FILE}); remove it or choose another directory")
    for name in names:
        if not name or not all(c.isalnum() or c in "-_" for c in name):
            raise UserError(f"{name!r}: not a node name (expected letters, digits, - and _)")
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"{directory}: cannot make the keys directory ({error.strerror})") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)  # 5 min: clock skew
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"fesloop throw-away CA {now:%Y-%m-%d %H:%M:%S}")])
    ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
               .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                            crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
               .sign(ca_key, hashes.SHA256()))
    alternative_names = [_alternative_name(host) for host in dict.fromkeys((*LOOPBACK, *hosts))]
    written = [_write(directory / CA_FILE, ca_cert.public_bytes(serialization.Encoding.PEM))]
    passwords = []
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
                # every node both listens (server) and connects (client) in the full mesh
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(alternative_names), critical=False)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        written.append(_write(directory / f"{name}.key", key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()), secret=True))
        written.append(_write(directory / f"{name}.pem", cert.public_bytes(serialization.Encoding.PEM)))
        passwords.append(f"{name}:{secrets.token_urlsafe(24)}\n")
    written.append(_write(directory / PASSWORDS_FILE, "".join(passwords).encode(), secret=True))
    return written


def _alternative_name(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write(path: Path, data: bytes, secret: bool = False) -> Path:
    # a secret is created 0600 from the start: never readable by others, not even for a moment
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    with os.fdopen(descriptor, "wb") as file:
        file.write(data)
    return path
