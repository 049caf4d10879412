"""X.509 for ``--secure``: a CA made per run (or per fleet) and one certificate per process, for Zenoh's
mutual TLS. Made with the ``cryptography`` package: ECDSA P-256 keys, SHA-256 signatures.

- The CA (``ca.pem``; its key ``ca.key`` only signs: launch.secure deletes it once every certificate is made)
  is valid for a certificate only: ``BasicConstraints(ca=True, path_length=0)``.
- A process's certificate names its identity as the subject's common name (``agent-3``), which the
  router's policy matches (``cert_common_names``), and is usable for client authentication only.
- A router's certificate is also usable for server authentication and names the addresses it listens
  on (subjectAltName: IP addresses and DNS names), which a client checks on connect; a process's
  certificate cannot pose as a router to another process.

Every file is written by :func:`write_private`: created anew (``O_EXCL``) without following a
symbolic link (``O_NOFOLLOW``), mode 0600, in a directory of mode 0700 owned by the caller
(:func:`private_dir`).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import stat
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_CERT, CA_KEY = "ca.pem", "ca.key"
VALID_DAYS = 30  # a run's or a fleet's credentials are made for it: a month is plenty


def private_dir(path: Path) -> Path:
    """``path`` as a directory of mode 0700 owned by us (made if missing). A symbolic link, a
    directory of another owner or anything else there is refused (ValueError)."""
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{path}: expected a directory, not a link or a file")
    if st.st_uid != os.getuid():
        raise ValueError(f"{path}: owned by uid {st.st_uid}, not by us ({os.getuid()})")
    os.chmod(path, 0o700, follow_symlinks=False)
    return path


def write_private(path: Path, data: bytes | str) -> None:
    """Write ``data`` to a new file ``path``, mode 0600. An existing file (or link) there is removed
    first, never written through."""
    raw = data.encode() if isinstance(data, str) else data
    try:
        os.unlink(path)  # (removes a link itself, not what it points to)
    except FileNotFoundError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(raw)


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hysense"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_ca(out: Path, name: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A new CA ``hysense {name}``: writes ``out/ca.pem`` and ``out/ca.key``; returns both."""
    key = _key()
    now = datetime.datetime.now(datetime.UTC)
    until = now + datetime.timedelta(days=VALID_DAYS)
    cert = (x509.CertificateBuilder().subject_name(_name(f"hysense {name} CA")).issuer_name(_name(f"hysense {name} CA"))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    write_private(out / CA_CERT, cert.public_bytes(serialization.Encoding.PEM))
    write_private(out / CA_KEY, _pem_key(key))
    return cert, key


def issue(out: Path, ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey], identity: str,
          server_names: list[str] | None = None) -> tuple[Path, Path]:
    """Certificate and key of ``identity`` (the common name), signed by ``ca``: ``out/{identity}.pem``
    and ``out/{identity}.key``. ``server_names`` (a router): the addresses or DNS names it is reached
    by; the certificate then also authenticates a server. Returns (certificate, key) paths."""
    ca_cert, ca_key = ca
    key = _key()
    now = datetime.datetime.now(datetime.UTC)
    until = now + datetime.timedelta(days=VALID_DAYS)
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server_names else [])
    b = (x509.CertificateBuilder().subject_name(_name(identity)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(until)
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    if server_names:
        alt: list[x509.GeneralName] = []
        for n in dict.fromkeys(server_names):
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(n)))
            except ValueError:
                alt.append(x509.DNSName(n))
        b = b.add_extension(x509.SubjectAlternativeName(alt), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    crt, kp = out / f"{identity}.pem", out / f"{identity}.key"
    write_private(crt, cert.public_bytes(serialization.Encoding.PEM))
    write_private(kp, _pem_key(key))
    return crt, kp


def common_name(path: Path) -> str:
    """The subject's common name of the certificate at ``path``."""
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)
