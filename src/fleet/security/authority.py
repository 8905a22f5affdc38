"""The fleet's certificate authority: ``fleet keys init DIR``, ``fleet keys issue DIR ROLE NAME``
and ``fleet keys revoke DIR NAME``.

One directory holds the fleet's keys, as PEM files:

- ``ca.crt`` / ``ca.key``: the fleet CA (ECDSA P-256, self-signed, ``CA:TRUE, pathlen:0``);
- ``ca.crl``: the certificates the CA has revoked (an X.509 CRL it signs; empty at ``init``),
  which the router enforces (``fleet.security.gateway``);
- ``<NAME>.crt`` / ``<NAME>.key``: one certificate per process, signed by the CA, whose subject
  common name (CN) is ``NAME`` and organizational unit (OU) is its role. The router's access
  control identifies every other process by that CN (``fleet.security.acl``); its gateway
  refuses a certificate whose OU is not the role the CN names.

Roles and their names (:func:`fleet.schemas.security.name_fault`, one rule for ``issue`` and the
config): ``router`` (``router`` or ``router-<suffix>``; its certificate also names the hosts it
is reached at, ``--hosts``), ``master`` (``master``, ``master-<suffix>``), ``robot``
(``robot-<id>``, the robot id of the fleet config), ``sim`` (``sim``, ``sim-<suffix>``: the
simulator, which publishes ground truth) and ``operator`` (people and their tools: status, echo,
drive, e-stop, record, view; any name the other roles do not reserve).

Only a router's certificate can serve: it alone carries subject alternative names and the TLS
server-auth extended key usage (beside client auth, as a router in a mesh connects to others).
Every other certificate is client-auth only, with no SAN, so a client (rustls) refuses a
listener presenting one, name checking on or off.

Private keys are written with mode 0600 and never overwritten; the CA key stays in DIR: keep DIR
on the machine that issues. ``revoke`` moves the revoked pair aside (``NAME.crt.revoked-<serial
hex>``), so that NAME can be issued again.

Everything here uses the ``cryptography`` package; no ``openssl`` binary is needed.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fleet.schemas.security import CERT_ROLES, name_fault
from fleet.security.errors import SecurityError

__all__ = [
    "CA_CERT",
    "CA_CRL",
    "CA_KEY",
    "ROLES",
    "Issued",
    "Revoked",
    "cert_path",
    "check_name",
    "common_name_of",
    "init_ca",
    "issue",
    "issue_fleet",
    "key_path",
    "load_crl",
    "new_ca",
    "revoke",
    "sign_leaf",
    "verify_issued",
]

CA_CERT = "ca.crt"
CA_KEY = "ca.key"
CA_CRL = "ca.crl"
ROLES = CERT_ROLES
# Validity (days) of the CA and of the certificates it issues.
CA_DAYS = 3650
CERT_DAYS = 825


@dataclass(frozen=True)
class Issued:
    """Files written by :func:`issue`: certificate and key paths, CN and role."""

    cert: Path
    key: Path
    common_name: str
    role: str


def cert_path(directory: Path, name: str) -> Path:
    """``DIR/<name>.crt``."""
    return Path(directory) / f"{name}.crt"


def key_path(directory: Path, name: str) -> Path:
    """``DIR/<name>.key``."""
    return Path(directory) / f"{name}.key"


def check_name(role: str, name: str) -> str:
    """``name`` if it is a valid certificate name for ``role``
    (:func:`fleet.schemas.security.name_fault`).

    Raises:
        SecurityError: unknown role, a name that is not ``[A-Za-z0-9_.-]`` (1-63 characters,
            not ``ca``), or a name that does not fit the role.
    """
    fault = name_fault(role, name)
    if fault is not None:
        raise SecurityError(fault)
    return name


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (never overwrite a key)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SecurityError(f"{path} exists; remove it first to replace it") from None
    except OSError as exc:
        raise SecurityError(f"cannot write {path}: {exc}") from None
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def _write_public(path: Path, data: bytes) -> None:
    if path.exists():
        raise SecurityError(f"{path} exists; remove it first to replace it")
    try:
        path.write_bytes(data)
    except OSError as exc:
        raise SecurityError(f"cannot write {path}: {exc}") from None


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    """Signatures only (ECDSA); a CA also signs certificates and CRLs."""
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def new_ca(
    common_name: str, days: int = CA_DAYS
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A new self-signed CA (certificate and key, in memory) whose CN is ``common_name``."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )
    now = _now()
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def init_ca(directory: Path, fleet: str = "fleet", days: int = CA_DAYS) -> Path:
    """Create the fleet CA in ``directory`` (made if missing): ``ca.crt``, ``ca.key`` and an
    empty CRL ``ca.crl``.

    Args:
        directory: where the keys live.
        fleet: put in the CA's common name (``<fleet> fleet CA``).
        days: validity (days).

    Returns:
        The CA certificate's path.

    Raises:
        SecurityError: the files exist already or cannot be written.
    """
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SecurityError(f"cannot create {directory}: {exc}") from None
    cert, key = new_ca(f"{fleet} fleet CA", days)
    crt, pem, crl = directory / CA_CERT, directory / CA_KEY, directory / CA_CRL
    if crt.exists() or pem.exists():
        raise SecurityError(f"{directory} already holds a CA ({CA_CERT}, {CA_KEY})")
    _write_private(pem, _key_pem(key))
    _write_public(crt, cert.public_bytes(serialization.Encoding.PEM))
    _write_replacing(crl, _sign_crl((cert, key), [], 1))
    return crt


def _load_ca(directory: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    crt, pem = Path(directory) / CA_CERT, Path(directory) / CA_KEY
    try:
        cert = x509.load_pem_x509_certificate(crt.read_bytes())
        key = serialization.load_pem_private_key(pem.read_bytes(), password=None)
    except FileNotFoundError:
        raise SecurityError(
            f"no CA in {directory}: run `fleet keys init {directory}` first"
        ) from None
    except (OSError, ValueError) as exc:
        raise SecurityError(f"cannot read the CA in {directory}: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise SecurityError(f"{pem}: not an EC private key")
    return cert, key


def _san(name: str, hosts: tuple[str, ...]) -> x509.SubjectAlternativeName:
    entries: list[x509.GeneralName] = []
    for host in (name, *hosts):
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            entries.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(list(dict.fromkeys(entries)))


def sign_leaf(
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
    key: ec.EllipticCurvePrivateKey,
    role: str,
    name: str,
    hosts: tuple[str, ...],
    days: int,
) -> x509.Certificate:
    """A certificate for ``key`` with CN ``name`` and OU ``role``, signed by ``ca``: a router's
    is good for server and client auth and names ``hosts``; any other is client auth only."""
    ca_cert, ca_key = ca
    now = _now()
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
            x509.NameAttribute(NameOID.COMMON_NAME, name),
        ]
    )
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if role == "router":
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
    )
    if role == "router":
        builder = builder.add_extension(_san(name, hosts), critical=False)
    return builder.sign(ca_key, hashes.SHA256())


def issue(
    directory: Path,
    role: str,
    name: str,
    hosts: tuple[str, ...] = (),
    days: int = CERT_DAYS,
) -> Issued:
    """Issue ``DIR/<name>.crt`` and ``DIR/<name>.key`` for a process of ``role``.

    Args:
        directory: the directory holding the CA (:func:`init_ca`).
        role: one of :data:`ROLES`.
        name: the certificate's common name (:func:`check_name`).
        hosts: a router's host names or IP addresses (subject alternative names beside
            ``name``, ``localhost`` and ``127.0.0.1``): those clients connect to, e.g.
            ``198.18.0.1`` or ``router.lab``. Only routers serve, so only they take hosts.
        days: validity (days).

    Raises:
        SecurityError: bad role or name, hosts for another role than router, no CA, or the
            files exist already.
    """
    check_name(role, name)
    if hosts and role != "router":
        raise SecurityError(
            f"--hosts is for router certificates only: a {role} certificate cannot serve, so "
            "it names no host"
        )
    if role == "router":
        hosts = (*hosts, "localhost", "127.0.0.1")
    ca = _load_ca(directory)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = sign_leaf(ca, key, role, name, tuple(hosts), days)
    crt, pem = cert_path(directory, name), key_path(directory, name)
    if crt.exists() or pem.exists():
        raise SecurityError(f"{crt} or {pem} exists already; remove both to issue {name!r} again")
    _write_private(pem, _key_pem(key))
    _write_public(crt, cert.public_bytes(serialization.Encoding.PEM))
    return Issued(crt, pem, name, role)


def issue_fleet(
    directory: Path,
    robot_ids: tuple[int, ...] | list[int],
    fleet: str = "fleet",
    hosts: tuple[str, ...] = (),
    operators: tuple[str, ...] = ("operator",),
) -> dict[str, Issued]:
    """A new fleet CA in ``directory`` and every process's certificate, at once.

    The names are those a ``[security]`` section expects by default: ``router`` (also for
    ``hosts``), ``master``, ``sim``, ``robot-<id>`` for every id in ``robot_ids``, and each of
    ``operators`` (role operator).

    Args:
        directory: where the CA and the certificates go (made if missing; must hold no CA).
        robot_ids: the fleet's robot ids.
        fleet: put in the CA's common name.
        hosts: host names or addresses the router is reached at, beside localhost/127.0.0.1.
        operators: operator certificate names.

    Returns:
        Certificate name -> the files written.

    Raises:
        SecurityError: the directory holds a CA or a certificate of these names already, or a
            name is not valid for its role.
    """
    plan = [("router", "router"), ("master", "master"), ("sim", "sim")]
    plan += [("robot", f"robot-{int(rid)}") for rid in robot_ids]
    plan += [("operator", name) for name in operators]
    for role, name in plan:
        check_name(role, name)
    init_ca(directory, fleet=fleet)
    return {
        name: issue(directory, role, name, hosts=tuple(hosts) if role == "router" else ())
        for role, name in plan
    }


def common_name_of(path: Path) -> str:
    """The subject common name of the PEM certificate at ``path``.

    Raises:
        SecurityError: unreadable, or not a certificate with one CN.
    """
    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except (OSError, ValueError) as exc:
        raise SecurityError(f"cannot read certificate {path}: {exc}") from None
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if len(names) != 1:
        raise SecurityError(f"{path}: expected one common name, found {len(names)}")
    return str(names[0].value)


def verify_issued(ca: Path, cert: Path) -> None:
    """Check that the certificate at ``cert`` was signed by the CA at ``ca`` and is valid now.

    Raises:
        SecurityError: it was not, or a file cannot be read.
    """
    try:
        ca_cert = x509.load_pem_x509_certificate(Path(ca).read_bytes())
        leaf = x509.load_pem_x509_certificate(Path(cert).read_bytes())
    except (OSError, ValueError) as exc:
        raise SecurityError(f"cannot read {ca} or {cert}: {exc}") from None
    try:
        leaf.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(f"{cert} was not issued by the CA {ca}") from None
    now = _now()
    if not (leaf.not_valid_before_utc <= now <= leaf.not_valid_after_utc):
        raise SecurityError(
            f"{cert} is not valid now (valid {leaf.not_valid_before_utc} to "
            f"{leaf.not_valid_after_utc})"
        )


@dataclass(frozen=True)
class Revoked:
    """What :func:`revoke` did: the name and serial revoked, the CRL written (its CRL number
    and how many serials it lists), and where the certificate's files went."""

    name: str
    serial: int
    crl: Path
    crl_number: int
    listed: int
    moved: tuple[Path, ...]


def _sign_crl(
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
    revoked: list[x509.RevokedCertificate],
    number: int,
) -> bytes:
    """A CRL (PEM) listing ``revoked``, CRL number ``number``, signed by ``ca``."""
    ca_cert, ca_key = ca
    now = _now()
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (
        x509.CertificateRevocationListBuilder()
        .issuer_name(ca_cert.subject)
        .last_update(now - dt.timedelta(minutes=5))
        # Nothing re-signs it on a schedule: it holds until the CA itself expires.
        .next_update(ca_cert.not_valid_after_utc)
        .add_extension(x509.CRLNumber(number), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
    )
    for entry in revoked:
        builder = builder.add_revoked_certificate(entry)
    return builder.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM)


def _write_replacing(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` at once (a reader sees the old file or the new, never half)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        raise SecurityError(f"cannot write {path}: {exc}") from None


def load_crl(crl: Path, ca: x509.Certificate) -> x509.CertificateRevocationList:
    """The CRL at ``crl`` (PEM), checked to be signed by ``ca``.

    Raises:
        SecurityError: unreadable, not a CRL, or not signed by ``ca`` (the text names the file).
    """
    try:
        loaded = x509.load_pem_x509_crl(Path(crl).read_bytes())
    except (OSError, ValueError) as exc:
        raise SecurityError(f"cannot read the CRL {crl}: {exc}") from None
    public = ca.public_key()
    if (
        loaded.issuer != ca.subject
        or not isinstance(public, ec.EllipticCurvePublicKey)
        or not loaded.is_signature_valid(public)
    ):
        raise SecurityError(f"the CRL {crl} is not signed by the fleet CA ({ca.subject})")
    return loaded


def revoke(directory: Path, name: str) -> Revoked:
    """Revoke ``DIR/<name>.crt``: add its serial to ``DIR/ca.crl`` (re-signed, CRL number + 1;
    made if missing) and move ``<name>.crt`` and ``<name>.key`` aside to
    ``<file>.revoked-<serial hex>``, so that ``name`` can be issued again.

    Raises:
        SecurityError: no CA, no certificate ``name`` (or it was revoked already), a
            certificate another CA issued, or a CRL that does not verify.
    """
    directory = Path(directory)
    ca = _load_ca(directory)
    crt = cert_path(directory, name)
    if not crt.exists():
        gone = sorted(p.name for p in directory.glob(f"{name}.crt.revoked-*"))
        if gone:
            raise SecurityError(f"{name} is revoked already ({', '.join(gone)})")
        raise SecurityError(f"no certificate {name!r} in {directory} ({crt.name} is absent)")
    verify_issued(directory / CA_CERT, crt)
    serial = x509.load_pem_x509_certificate(crt.read_bytes()).serial_number
    crl_file = directory / CA_CRL
    revoked: list[x509.RevokedCertificate] = []
    number = 0
    if crl_file.exists():
        old = load_crl(crl_file, ca[0])
        if old.get_revoked_certificate_by_serial_number(serial) is not None:
            raise SecurityError(f"{name} (serial {serial:x}) is revoked already in {crl_file}")
        revoked = list(old)
        number = old.extensions.get_extension_for_class(x509.CRLNumber).value.crl_number
    entry = x509.RevokedCertificateBuilder().serial_number(serial).revocation_date(_now()).build()
    revoked.append(entry)
    _write_replacing(crl_file, _sign_crl(ca, revoked, number + 1))
    moved = []
    for path in (crt, key_path(directory, name)):
        if path.exists():
            target = path.with_name(f"{path.name}.revoked-{serial:x}")
            os.replace(path, target)
            moved.append(target)
    return Revoked(name, serial, crl_file, number + 1, len(revoked), tuple(moved))
