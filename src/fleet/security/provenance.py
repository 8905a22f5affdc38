"""Goals with provenance: whoever sets a goal signs it, and a goal is kept only if its signature
verifies against the fleet CA (:class:`GoalSeal`).

A goal is set by the master, or, in decentralized mode or with master failover, by the robot's own
agent (the same rule as the access control's goal publishing, :func:`robots_set_goals`). The setter
signs the goal's fields (with the fleet name, so a goal of one fleet is no goal of another) with its
certificate's ECDSA key and puts its certificate beside the signature (``Goal.signer_b64``,
``Goal.signature_b64``, base64 DER). A receiver accepts robot ``k``'s goal only when:

- the certificate was issued by the fleet CA and is valid now;
- its role (OU) and name (CN) may set robot ``k``'s goal: role ``master`` with a CN of
  ``[security] master``; or role ``robot`` with CN ``robot-<k>``, when robots set goals;
- the signature verifies over the goal's fields.

So a certificate cannot lie about another robot's goal, however often it answers, and a goal a
process relays (a query's answer) is as good as the setter's own. What it does not stop: a
setter's own certificate replaying a goal it signed earlier (the same goal, or one of an earlier
run of the fleet) for a robot it may set goals for.

Without ``[security]`` there are no keys: :data:`OPEN` signs nothing and accepts every goal.
A seal is thread-safe: Zenoh's threads verify while the control loop signs.
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import logging
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from cryptography import x509
from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from fleet.schemas import keys
from fleet.schemas.config import FleetConfig
from fleet.schemas.messages import Goal
from fleet.schemas.security import TlsFiles
from fleet.schemas.wire import pack_map
from fleet.security.errors import SecurityError

__all__ = [
    "OPEN",
    "CertSeal",
    "GoalSeal",
    "Setter",
    "one_per_robot",
    "refusals_line",
    "robots_set_goals",
    "seal_for",
    "trusted_answers",
]

log = logging.getLogger(__name__)

_SIGNATURE = ec.ECDSA(hashes.SHA256())
# Bounds of the caches of certificates seen and goals verified: a flood of distinct ones can
# only make the seal verify again, never grow without bound.
_CACHE_ENTRIES = 256


def robots_set_goals(config: FleetConfig) -> bool:
    """Whether a robot's own agent sets its goal (decentralized mode, or master failover): then
    its certificate may sign it, as the access control lets it publish it."""
    return config.mode == "decentralized" or config.failover.enabled


@dataclass(frozen=True)
class Setter:
    """Who signed a goal: the certificate's CN and role (OU)."""

    name: str
    role: str


def _content(fleet: str, goal: Goal) -> bytes:
    """The bytes signed: the fleet name and every field of ``goal`` but the signature's."""
    body = goal.model_dump(mode="json", exclude={"signer_b64", "signature_b64"})
    return pack_map({"fleet": fleet, "schema": goal.schema_name, **body})


def _only(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> str:
    values = cert.subject.get_attributes_for_oid(oid)
    return str(values[0].value) if len(values) == 1 else ""


class GoalSeal(Protocol):
    """What a process does with goals: sign those it sets, check those it hears."""

    @property
    def signs(self) -> bool:
        """Whether :meth:`sign` adds a signature."""
        ...

    def sign(self, goal: Goal) -> Goal:
        """``goal`` as this process publishes it."""
        ...

    def check(self, goal: Goal) -> str | None:
        """None when ``goal`` may be kept, else why not, in a few words."""
        ...

    def setter(self, goal: Goal) -> Setter | None:
        """Who signed ``goal`` (after :meth:`check` passed), None if nobody or unknown."""
        ...


class CertSeal:
    """Signs the goals this process sets and verifies those it hears, with the fleet's
    certificates (module docstring).

    Args:
        fleet: the fleet name (signed with every goal).
        ca: the fleet CA's certificate.
        masters: CNs that may set any robot's goal (``[security] master``).
        robots_sign: robot ``k``'s certificate may set robot ``k``'s goal.
        own: this process's certificate and key, to sign with; None verifies only.
        now: the wall clock (certificate validity), injected for tests.
    """

    def __init__(
        self,
        fleet: str,
        ca: x509.Certificate,
        masters: tuple[str, ...],
        robots_sign: bool,
        own: tuple[x509.Certificate, ec.EllipticCurvePrivateKey] | None = None,
        now: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC),
    ) -> None:
        self._fleet = fleet
        self._ca = ca
        self._masters = frozenset(masters)
        self._robots_sign = robots_sign
        self._now = now
        self._lock = threading.Lock()
        self._signers: dict[str, _Signer | str] = {}  # signer_b64 -> signer, or why refused
        self._verified: dict[tuple[str, bytes, str], bool] = {}
        self._signed: dict[int, Goal] = {}  # robot id -> its newest signed goal
        self._own = own
        der = b"" if own is None else own[0].public_bytes(serialization.Encoding.DER)
        self._own_b64 = base64.b64encode(der).decode("ascii")

    @property
    def signs(self) -> bool:
        """Whether this seal has a key (``sign`` adds a signature)."""
        return self._own is not None

    def sign(self, goal: Goal) -> Goal:
        """``goal`` signed by this process; unchanged without a key. A goal resent unchanged
        gets the same signature, so its bytes repeat (``skip_repeats`` downstream)."""
        if self._own is None:
            return goal
        unsigned = goal.model_copy(update={"signer_b64": "", "signature_b64": ""})
        with self._lock:
            last = self._signed.get(goal.robot_id)
        if (
            last is not None
            and last.model_copy(update={"signer_b64": "", "signature_b64": ""}) == unsigned
        ):
            return last
        signature = self._own[1].sign(_content(self._fleet, unsigned), _SIGNATURE)
        signed = unsigned.model_copy(
            update={
                "signer_b64": self._own_b64,
                "signature_b64": base64.b64encode(signature).decode("ascii"),
            }
        )
        with self._lock:
            self._signed[goal.robot_id] = signed
        return signed

    def check(self, goal: Goal) -> str | None:
        """None when ``goal`` verifies (module docstring), else why not, in a few words."""
        if not goal.signer_b64 or not goal.signature_b64:
            return "unsigned goal"
        signer = self._signer(goal.signer_b64)
        if isinstance(signer, str):
            return signer
        who = signer.setter
        if not self._may_set(who, goal.robot_id):
            return f"{who.role} {who.name!r} may not set robot {goal.robot_id}'s goal"
        content = _content(self._fleet, goal)
        # Keyed on the signer too: the same signature under another certificate is another
        # claim, and must neither pass nor spoil the genuine one.
        memo = (goal.signer_b64, content, goal.signature_b64)
        with self._lock:
            known = self._verified.get(memo)
        if known is None:
            known = _signature_holds(signer.key, goal.signature_b64, content)
            with self._lock:
                if len(self._verified) >= _CACHE_ENTRIES:
                    self._verified.clear()
                self._verified[memo] = known
        return None if known else f"bad signature of {who.role} {who.name!r}"

    def setter(self, goal: Goal) -> Setter | None:
        """Who signed ``goal`` (call after :meth:`check` passed), None if unsigned or refused."""
        found = self._signer(goal.signer_b64) if goal.signer_b64 else None
        return found.setter if isinstance(found, _Signer) else None

    def _may_set(self, setter: Setter, robot_id: int) -> bool:
        if setter.role == "master":
            return setter.name in self._masters
        return self._robots_sign and setter.role == "robot" and setter.name == f"robot-{robot_id}"

    def _signer(self, signer_b64: str) -> _Signer | str:
        """The certificate's signer if the fleet CA issued it and it is valid now, else why not
        (parsed and checked against the CA once per certificate; validity every time)."""
        with self._lock:
            known = self._signers.get(signer_b64)
        if known is None:
            known = _examine(self._ca, signer_b64)
            with self._lock:
                if len(self._signers) >= _CACHE_ENTRIES:
                    self._signers.clear()
                self._signers[signer_b64] = known
        if isinstance(known, str):
            return known
        if not (known.not_before <= self._now() <= known.not_after):
            return f"certificate of {known.setter.name!r} not valid now"
        return known


@dataclass(frozen=True)
class _Signer:
    """A certificate the fleet CA issued, parsed: who, its key and its validity."""

    setter: Setter
    key: ec.EllipticCurvePublicKey
    not_before: dt.datetime
    not_after: dt.datetime


def _examine(ca: x509.Certificate, signer_b64: str) -> _Signer | str:
    """``signer_b64`` (base64 DER) as a :class:`_Signer`, or why it is none."""
    try:
        cert = x509.load_der_x509_certificate(base64.b64decode(signer_b64, validate=True))
    except (binascii.Error, ValueError):
        return "signer not a certificate"
    try:
        cert.verify_directly_issued_by(ca)
        key = cert.public_key()
    except (ValueError, TypeError, InvalidSignature, UnsupportedAlgorithm):
        return "signer not issued by the fleet CA"
    name, role = _only(cert, NameOID.COMMON_NAME), _only(cert, NameOID.ORGANIZATIONAL_UNIT_NAME)
    if not name or not role or not isinstance(key, ec.EllipticCurvePublicKey):
        return "signer certificate without one CN, one role and an EC key"
    return _Signer(Setter(name, role), key, cert.not_valid_before_utc, cert.not_valid_after_utc)


def _signature_holds(key: ec.EllipticCurvePublicKey, signature_b64: str, content: bytes) -> bool:
    try:
        key.verify(base64.b64decode(signature_b64, validate=True), content, _SIGNATURE)
    except (binascii.Error, ValueError, InvalidSignature):
        return False
    return True


class _OpenSeal:
    """No ``[security]``: nothing is signed, every goal is accepted."""

    @property
    def signs(self) -> bool:
        return False

    def sign(self, goal: Goal) -> Goal:
        return goal

    def check(self, goal: Goal) -> str | None:
        return None

    def setter(self, goal: Goal) -> Setter | None:
        return None


OPEN: GoalSeal = _OpenSeal()


def _read(path: str, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SecurityError(f"cannot read {what} {path}: {exc}") from None


def seal_for(config: FleetConfig, fleet: str, tls: TlsFiles | None, *, signs: bool) -> GoalSeal:
    """The seal of a process of fleet ``fleet`` (``config``'s, or ``--fleet``) with TLS files
    ``tls``: :data:`OPEN` without
    them; with them, one that verifies against their CA and, if ``signs`` (the master, an agent
    whose robot sets its goal), signs with their certificate and key.

    Raises:
        SecurityError: a file cannot be read or is not a PEM certificate / EC key.
    """
    if tls is None or config.security is None:
        return OPEN
    try:
        ca = x509.load_pem_x509_certificate(_read(tls.ca, "the fleet CA"))
        own = None
        if signs:
            cert = x509.load_pem_x509_certificate(_read(tls.cert, "the certificate"))
            key = serialization.load_pem_private_key(_read(tls.key, "the key"), password=None)
            if not isinstance(key, ec.EllipticCurvePrivateKey):
                raise SecurityError(f"{tls.key}: not an EC private key")
            own = (cert, key)
    except ValueError as exc:
        raise SecurityError(f"cannot load the TLS files ({tls.ca}, {tls.cert}): {exc}") from None
    return CertSeal(fleet, ca, tuple(config.security.master), robots_set_goals(config), own=own)


def _same_place(a: Goal, b: Goal) -> bool:
    """Two answers that name one goal (to 1 cm)."""
    return round(a.x_m, 2) == round(b.x_m, 2) and round(a.y_m, 2) == round(b.y_m, 2)


def _role(seal: GoalSeal, goal: Goal) -> str:
    who = seal.setter(goal)
    return "" if who is None else who.role


def one_per_robot(
    answers: Iterable[tuple[Goal, str]], seal: GoalSeal, refuse: Callable[[str, str], None]
) -> dict[int, Goal]:
    """A goal query's answers reduced to one trusted goal per robot.

    The answers on ``robot/<k>/goal`` are robot ``k``'s agent's alone (the access control lets
    no other certificate reply there), so an answer counts once per key however often it
    comes: an answer on another robot's key, or one that fails ``seal.check``, is refused
    (``refuse(key, why)``); answers on one key that disagree keep the master's if the master
    signed all that agree, else that robot gets none (refused as conflicting).
    """
    by_robot: dict[int, list[Goal]] = {}
    where: dict[int, str] = {}
    for goal, key in answers:
        if keys.robot_id_from_key(key) != goal.robot_id:
            refuse(key, f"goal of robot {goal.robot_id} on {key}")
            continue
        why = seal.check(goal)
        if why is not None:
            refuse(key, why)
            continue
        by_robot.setdefault(goal.robot_id, []).append(goal)
        where[goal.robot_id] = key
    kept: dict[int, Goal] = {}
    for rid, goals in by_robot.items():
        first = goals[0]
        if all(_same_place(first, g) for g in goals):
            kept[rid] = first
            continue
        mastered = [g for g in goals if _role(seal, g) == "master"]
        if mastered and all(_same_place(mastered[0], g) for g in mastered):
            kept[rid] = mastered[0]
        else:
            refuse(where[rid], f"{len(goals)} answers for robot {rid} disagree")
    return kept


def refusals_line(refused: Iterable[tuple[str, str]]) -> str:
    """``(key, why)`` refusals of one query as one log line's text: each reason once, with its
    count, most frequent first, so a liar's hundred answers make one line."""
    counts = Counter(why for _key, why in refused)
    return "; ".join(f"{why} (x{n})" for why, n in counts.most_common())


def trusted_answers(
    answers: Iterable[tuple[Goal, str]],
    seal: GoalSeal,
    drop: Callable[[str, str], None],
    who: str,
) -> dict[int, Goal]:
    """:func:`one_per_robot`, with every refusal dropped and counted (``drop(key, why)``) and
    logged in one line for the query (``who``: "robot 3", "master")."""
    refused: list[tuple[str, str]] = []
    kept = one_per_robot(answers, seal, lambda key, why: refused.append((key, why)))
    for key, why in refused:
        drop(key, why)
    if refused:
        log.warning("%s: %d goal answers refused: %s", who, len(refused), refusals_line(refused))
    return kept
