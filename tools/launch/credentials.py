"""The credential files of a closed run: a private directory (0700) and files (0600) that
refuse to follow a symlink or overwrite, passwords, and the optional TLS material (a CA per
run and one certificate per principal). tools/launch/security.py builds the Zenoh
configurations that use them."""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from agent.errors import FormationError

WORLD = "world"  # the world's principal: its user name and its certificate's CN


class SecurityError(FormationError, ValueError):
    """A run, name or directory that cannot be secured; str() is one line."""



# --------------------------------------------------------------------------------------------
# Private files.


def private_dir(path: Path) -> Path:
    """Create ``path`` with mode 0700, or accept it if it is already a directory of ours that
    nobody else can read (checked without following a symlink)."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        st = os.lstat(path)
        if not stat.S_ISDIR(st.st_mode):
            raise SecurityError(f"{path}: exists and is not a directory") from None
        if st.st_uid != os.getuid() or stat.S_IMODE(st.st_mode) & 0o077:
            raise SecurityError(f"{path}: must be owned by uid {os.getuid()} with mode 0700 "
                                f"(it is {stat.S_IMODE(st.st_mode):o})") from None
    os.chmod(path, 0o700)  # mkdir's mode is reduced by the umask, never widened: be explicit
    return path


def write_private(path: Path, data: str | bytes) -> Path:
    """Write a new file readable by its owner only (0600). Refuses to overwrite or to follow
    a symlink, so nothing prepared in advance by someone else can be reused."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data.encode() if isinstance(data, str) else data)
    finally:
        os.close(fd)
    return path


def new_password() -> str:
    # 32 random bytes, URL-safe base64: no ':' (the dictionary's separator), no whitespace
    # (zenoh trims each line) and nothing that needs quoting in JSON.
    return secrets.token_urlsafe(32)


# --------------------------------------------------------------------------------------------
# TLS material (optional): a CA per run and one certificate per principal.


@dataclass(frozen=True)
class TlsFiles:
    ca: Path
    certs: dict[str, tuple[Path, Path]]  # principal -> (certificate, private key)


def make_tls(dir: Path, names: Iterable[str], world_addresses: Sequence[str] = ("127.0.0.1",),
             days: int = 2) -> TlsFiles:
    """A throwaway CA and one certificate per principal, CN = the principal's name (which the
    ACL can use as ``cert_common_names``). The world's certificate names ``world_addresses``
    (IP addresses or DNS names) so clients can keep verify_name_on_connect on."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    dir = private_dir(Path(dir))
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def key_pem(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("formation-run-ca"))
          .issuer_name(name("formation-run-ca")).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start)
          .not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    ca_path = write_private(dir / "ca.pem", ca.public_bytes(serialization.Encoding.PEM))
    # The CA's key is not written anywhere: nobody can mint another certificate for this run.

    certs = {}
    for cn in names:
        key = ec.generate_private_key(ec.SECP256R1())
        if cn == WORLD:
            sans: list[x509.GeneralName] = []
            for a in world_addresses:
                try:
                    sans.append(x509.IPAddress(ipaddress.ip_address(a)))
                except ValueError:
                    sans.append(x509.DNSName(a))
            eku = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
        else:
            sans, eku = [x509.DNSName(cn)], [ExtendedKeyUsageOID.CLIENT_AUTH]
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
                .sign(ca_key, hashes.SHA256()))
        c = write_private(dir / f"{cn}.crt", cert.public_bytes(serialization.Encoding.PEM))
        k = write_private(dir / f"{cn}.key", key_pem(key))
        certs[cn] = (c, k)
    return TlsFiles(ca_path, certs)
