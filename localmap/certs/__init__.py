"""``localmap certs``: the robot's own certificate authority and one certificate per service.

The secured Zenoh profile (``config/secure/``) runs TLS with mutual authentication: the router
and every service present a certificate signed by the robot CA, and the router's access control
tells the services apart by the certificate's common name (CN). So the CN is the role the
router's ACL knows: ``scanner``, ``mapper``, ``viewer``, ``base`` (the robot base's odometry),
``ros2-bridge``; ``router`` for the router itself. A board gets the CA certificate plus the
pairs of the services it runs; the CA key stays on the machine that issues certificates.

Files, all PEM, in one folder:

- ``ca.pem`` / ``ca.key``: the CA (ECDSA P-256, self-signed, may sign leaves only);
- ``<name>.pem`` / ``<name>.key``: a leaf (ECDSA P-256, PKCS#8 key), usable as both TLS server
  and client, with the given host names and addresses as subject alternative names, which a
  client checks against the address it dials (``verify_name_on_connect``).

Keys are written with mode 0600, and nothing is overwritten unless asked.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_NAME = "ca"
CA_COMMON_NAME = "localmap robot CA"
ROBOT_SET = ("router", "scanner", "mapper", "viewer", "base")
ROUTER_HOSTS = ("router", "localhost", "127.0.0.1", "::1")  # compose's service name, loopback
CA_DAYS = 3650
LEAF_DAYS = 1825

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOST = re.compile(rf"(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*\.?")


class CertError(ValueError):
    """A certificate cannot be made or read as asked."""


@dataclass(frozen=True, slots=True)
class Pair:
    """A certificate and its private key, as files."""

    name: str
    cert: Path
    key: Path


@dataclass(frozen=True, slots=True)
class CertInfo:
    """What ``localmap certs show`` prints about one certificate."""

    path: Path
    common_name: str
    issuer: str
    hosts: tuple[str, ...]
    not_after: dt.datetime
    is_ca: bool
    signed_by_ca: bool | None  # None: no ca.pem to check against


def pair(folder: Path, name: str) -> Pair:
    return Pair(name, folder / f"{name}.pem", folder / f"{name}.key")


def make_ca(
    folder: Path, *, common_name: str = CA_COMMON_NAME, days: int = CA_DAYS, force: bool = False
) -> Pair:
    """Create the robot CA in ``folder`` (``ca.pem``, ``ca.key``)."""
    out = pair(folder, CA_NAME)
    _check_free(out, force)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = _now()
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=_days(days)))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    _write(out, cert, key, folder)
    return out


# TLS with ECDSA keys signs, and a CA signs certificates and CRLs: every other use is off.
_UNUSED = ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement")


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    unused = dict.fromkeys(_UNUSED, False)
    return x509.KeyUsage(
        digital_signature=True, key_cert_sign=ca, crl_sign=ca, encipher_only=False,
        decipher_only=False, **unused,
    )  # fmt: skip


def issue(
    folder: Path,
    name: str,
    *,
    common_name: str | None = None,
    hosts: Sequence[str] = (),
    days: int = LEAF_DAYS,
    force: bool = False,
) -> Pair:
    """Sign ``<name>.pem`` and ``<name>.key`` with the CA in ``folder``; the CN defaults to
    ``name``."""
    if not _NAME.fullmatch(name) or name == CA_NAME:
        msg = f"certificate name {name!r}: use letters, digits, '_', '.', '-' (and not 'ca')"
        raise CertError(msg)
    cn = common_name or name
    sans = [_san(h) for h in _unique(hosts)]
    ca_cert, ca_key = load_ca(folder)
    out = pair(folder, name)
    _check_free(out, force)
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=_days(days)), _not_after(ca_cert)))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    _write(out, cert, key, folder)
    return out


def init_robot(
    folder: Path,
    *,
    router_hosts: Sequence[str] = (),
    days: int = LEAF_DAYS,
    ca_days: int = CA_DAYS,
    force: bool = False,
) -> list[Pair]:
    """The CA plus one certificate per role: router (with ``router_hosts``), scanner, mapper,
    viewer. Every file is checked before any is written, so a refusal leaves the folder as is."""
    for name in (CA_NAME, *ROBOT_SET):
        _check_free(pair(folder, name), force)
    for h in router_hosts:
        _san(h)
    made = [make_ca(folder, days=ca_days, force=force)]
    made.append(
        issue(folder, "router", hosts=[*ROUTER_HOSTS, *router_hosts], days=days, force=force)
    )
    made += [issue(folder, n, days=days, force=force) for n in ROBOT_SET if n != "router"]
    return made


def load_ca(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    ca = pair(folder, CA_NAME)
    if not ca.cert.exists() or not ca.key.exists():
        msg = f"no CA in {folder} (ca.pem and ca.key): run 'localmap certs init' first"
        raise CertError(msg)
    cert = x509.load_pem_x509_certificate(ca.cert.read_bytes())
    key = serialization.load_pem_private_key(ca.key.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        msg = f"{ca.key}: not an EC private key"
        raise CertError(msg)
    if cert.public_key() != key.public_key():
        msg = f"{ca.key} does not belong to {ca.cert}"
        raise CertError(msg)
    return cert, key


def inspect(folder: Path) -> list[CertInfo]:
    """Every ``*.pem`` in ``folder``, CA first, each checked against ``ca.pem`` when present."""
    ca_path = pair(folder, CA_NAME).cert
    ca = x509.load_pem_x509_certificate(ca_path.read_bytes()) if ca_path.exists() else None
    paths = sorted(folder.glob("*.pem"), key=lambda p: (p != ca_path, p.name))
    return [_info(p, ca) for p in paths]


def _info(path: Path, ca: x509.Certificate | None) -> CertInfo:
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError as e:
        msg = f"{path}: not a PEM certificate ({e})"
        raise CertError(msg) from None
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        hosts = tuple(
            [*san.get_values_for_type(x509.DNSName)]
            + [str(a) for a in san.get_values_for_type(x509.IPAddress)]
        )
    except x509.ExtensionNotFound:
        hosts = ()
    try:
        is_ca = cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        is_ca = False
    signed: bool | None = None
    if ca is not None:
        try:
            cert.verify_directly_issued_by(ca)
            signed = True
        except (ValueError, TypeError, InvalidSignature):
            signed = False
    return CertInfo(
        path=path,
        common_name=_cn(cert.subject),
        issuer=_cn(cert.issuer),
        hosts=hosts,
        not_after=_not_after(cert),
        is_ca=is_ca,
        signed_by_ca=signed,
    )


# ---------------------------------------------------------------------------------------------


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(microsecond=0)


def _days(days: int) -> int:
    if not 1 <= days <= 36500:
        msg = f"{days} days: use 1 to 36500"
        raise CertError(msg)
    return days


def _not_after(cert: x509.Certificate) -> dt.datetime:
    return cert.not_valid_after_utc


def _cn(name: x509.Name) -> str:
    attrs = name.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def _unique(items: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(i.strip() for i in items if i.strip()))


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host.strip("[]")))
    except ValueError:
        pass
    if not _HOST.fullmatch(host):
        msg = f"{host!r} is neither an IP address nor a host name"
        raise CertError(msg)
    return x509.DNSName(host.rstrip(".").lower())


def _check_free(p: Pair, force: bool) -> None:
    if force:
        return
    for f in (p.cert, p.key):
        if f.exists():
            msg = f"{f} exists; use --force to replace it"
            raise CertError(msg)


def _write(p: Pair, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey, folder: Path) -> None:
    fresh = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    if fresh:  # keys live here: private to the owner whatever the umask
        os.chmod(folder, 0o700)
    key_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _atomic(p.key, key_pem, 0o600)
    _atomic(p.cert, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _atomic(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to a new file beside ``path`` with ``mode`` from the start, then rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, mode)  # the umask may have narrowed the public files
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
