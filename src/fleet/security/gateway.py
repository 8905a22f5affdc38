"""The secured router's TLS gateway: revocation and roles, checked in front of the Zenoh router.

Zenoh's TLS link has no CRL option, and a zenoh-python router can neither see a client's
certificate serial nor close its session. So ``fleet router`` with ``[security]`` runs this
gateway on its public endpoints (``--zenoh-listen``) and the Zenoh router behind it:

- the gateway does mutual TLS with Python's ``ssl`` (the fleet CA, the router's certificate,
  a client certificate required), then checks the client's certificate (:func:`refusal`): its
  serial is not in the fleet's CRL (``fleet keys revoke``), and its OU (role) is the one role
  its CN may have (:func:`fleet.schemas.security.role_of_name`: ``robot-<id>`` a robot,
  ``master*`` the master, ``sim*`` a simulator, ``router*`` a router, other names operators;
  the config's lists are held to the same rule). A refused client is closed and logged, one
  line per CN per second with a count (:class:`~fleet.control.log_throttle.LogThrottle`);
- an accepted client is piped to the inner Zenoh router, which listens on 127.0.0.1 only with
  mutual TLS under an *internal* CA made in memory at start and trusted by nothing else
  (:class:`InnerHop`; its certificates sit in a private 0700 temporary folder removed at exit,
  its key nowhere). For that hop the gateway presents a certificate of the internal CA with the
  client's CN, so the Zenoh access control, which matches CNs, applies unchanged;
- the gateway reads the CRL file again when it changes (polled every
  :data:`CRL_POLL_S`) and then closes the live connections of every newly revoked serial: the
  Zenoh router sees the link drop and ends that session.

A CRL file that is absent at start leaves revocation off (one warning) until it appears; one
that does not verify against the fleet CA is refused at start and, at a reload, logged while
the previous list stays in force.

The gateway runs an asyncio loop in one thread of the router's process (:class:`Gateway`, a
context manager). Outgoing mesh connections (``--zenoh-connect``) are Zenoh's own.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import shutil
import ssl
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from fleet.bus import free_port
from fleet.control.log_throttle import LogThrottle
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles, role_of_name
from fleet.security.authority import crl_number, load_crl, new_ca, sign_leaf
from fleet.security.errors import SecurityError

__all__ = [
    "CRL_POLL_S",
    "Gateway",
    "InnerHop",
    "Peer",
    "RevocationList",
    "refusal",
]

log = logging.getLogger(__name__)

# How often the CRL file's stat is read (s): a revocation closes live sessions within this.
CRL_POLL_S = 1.0
# A client's TLS handshake, and the inner hop's connect, each get at most this (s).
_HANDSHAKE_S = 5.0
# Bytes read at once from either side of a piped connection.
_CHUNK_BYTES = 65536
# Connections in TLS handshake or piped at once, at most.
_MAX_CLIENTS = 512
# How long a closing pipe waits for its last bytes to go out (s).
_FLUSH_S = 1.0
# How long stopping waits for the gateway's thread (s).
_STOP_S = 5.0
# The inner hop's certificates (days): they die with the process, so they need not expire sooner.
_INNER_DAYS = 3650


@dataclass(frozen=True)
class Peer:
    """What the gateway reads from a client's certificate."""

    common_name: str
    role: str | None
    serial: int

    @classmethod
    def from_der(cls, der: bytes) -> Peer:
        """The CN, OU and serial of a DER certificate (CN "" unless exactly one; OU None
        unless exactly one).

        Raises:
            ValueError: not a certificate.
        """
        cert = x509.load_der_x509_certificate(der)
        cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        ous = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
        return cls(
            common_name=str(cns[0].value) if len(cns) == 1 else "",
            role=str(ous[0].value) if len(ous) == 1 else None,
            serial=cert.serial_number,
        )


def refusal(peer: Peer, revoked: frozenset[int]) -> str | None:
    """Why the gateway refuses ``peer`` (one line), or None to let it through."""
    if peer.serial in revoked:
        return f"certificate {peer.common_name!r} (serial {peer.serial:x}) is revoked"
    expected = role_of_name(peer.common_name)
    if expected is None:
        return f"{peer.common_name!r} is no fleet certificate name"
    if peer.role != expected:
        return (
            f"certificate {peer.common_name!r} has role {peer.role!r}, but that name is "
            f"a {expected}'s"
        )
    return None


class RevocationList:
    """The fleet CRL file and the serials it revokes, read again when its stat changes."""

    def __init__(self, path: Path, ca_file: str) -> None:
        """Read the CRL (absent: revocation off, one warning).

        Raises:
            SecurityError: the CA or the CRL cannot be read, or the CRL is not the CA's.
        """
        self.path = Path(path)
        try:
            self._ca = x509.load_pem_x509_certificate(Path(ca_file).read_bytes())
        except (OSError, ValueError) as exc:
            raise SecurityError(f"cannot read the fleet CA {ca_file}: {exc}") from None
        self.serials: frozenset[int] = frozenset()
        self._stamp: tuple[int, ...] | None = None
        self._number = -1  # the newest CRL number loaded: an older list never replaces it
        if self._stat() is None:
            log.warning(
                "no CRL at %s: revocation is not enforced until it appears (fleet keys init "
                "writes it, fleet keys revoke updates it)",
                self.path,
            )
            return
        self._load()

    def _stat(self) -> tuple[int, ...] | None:
        """What tells a changed file (inode and ctime too: a copy keeping mtime and size)."""
        try:
            st = self.path.stat()
        except OSError:
            return None
        return (st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size)

    def _load(self) -> None:
        """Read the file; a list older than the one in force (a lower CRL number, such as
        the empty one ``fleet keys init`` wrote) is refused: it would un-revoke.

        Raises:
            SecurityError: unreadable, not the CA's, or older than the list in force.
        """
        self._stamp = self._stat()
        crl = load_crl(self.path, self._ca)
        number = crl_number(crl)
        if number < self._number:
            raise SecurityError(
                f"{self.path}: CRL number {number} is older than the list in force ({self._number})"
            )
        self._number = number
        self.serials = frozenset(entry.serial_number for entry in crl)

    def poll(self) -> frozenset[int]:
        """Read the file again if it changed; the serials newly revoked (empty if none). A CRL
        that does not verify is logged and the list in force kept."""
        stamp = self._stat()
        if stamp is None or stamp == self._stamp:
            return frozenset()
        before = self.serials
        try:
            self._load()
        except SecurityError as exc:
            log.error("%s; keeping the previous revocation list (%d serials)", exc, len(before))
            return frozenset()
        log.info("CRL %s loaded: %d revoked serials", self.path, len(self.serials))
        return self.serials - before


class InnerHop:
    """The internal CA of the hop from the gateway to the Zenoh router, made in memory.

    Its files (the CA certificate, the inner router's certificate and key, one client
    certificate per CN) are written to a private temporary folder (mode 0700), removed by
    :meth:`close`; the internal CA's key is never written.
    """

    def __init__(self) -> None:
        self._ca = new_ca("fleet router's internal hop CA", days=_INNER_DAYS)
        self._dir = Path(tempfile.mkdtemp(prefix="fleet-gateway-"))  # mode 0700
        # Clients' certificates apart from the hop's own files, so no CN names one of those.
        self._clients = self._dir / "clients"
        self._clients.mkdir(mode=0o700)
        self.port = free_port()
        self._contexts: dict[str, ssl.SSLContext] = {}
        self._trust = self._dir / "ca.crt"
        self._trust.write_bytes(self._ca[0].public_bytes(serialization.Encoding.PEM))
        cert, key = self._mint(self._dir, "router", "router", ("127.0.0.1",))
        self._tls = TlsFiles(ca=str(self._trust), cert=str(cert), key=str(key))

    @property
    def endpoint(self) -> str:
        """Where the inner Zenoh router listens."""
        return f"tls/127.0.0.1:{self.port}"

    def router_tls(self, fleet: TlsFiles, mesh: bool) -> TlsFiles:
        """The inner router's TLS files. Alone, the internal CA's only. In a mesh (it connects
        to other routers, whose gateways want the fleet's router certificate) it presents the
        fleet's router certificate and trusts both CAs: the cost is that its 127.0.0.1
        listener then also takes fleet certificates without the gateway's checks."""
        if not mesh:
            return self._tls
        bundle = self._dir / "trust.crt"
        bundle.write_bytes(self._trust.read_bytes() + Path(fleet.ca).read_bytes())
        self._trust = bundle
        return fleet.model_copy(update={"ca": str(bundle)})

    def _mint(
        self, folder: Path, role: str, name: str, hosts: tuple[str, ...] = ()
    ) -> tuple[Path, Path]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = sign_leaf(self._ca, key, role, name, hosts, _INNER_DAYS)
        # name is a checked certificate name (role_of_name), so a safe file name.
        crt, pem = folder / f"{name}.crt", folder / f"{name}.key"
        crt.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        pem.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
        pem.chmod(0o600)
        return crt, pem

    def client_context(self, peer: Peer) -> ssl.SSLContext:
        """An SSL context that presents a certificate with ``peer``'s CN and role to the inner
        router (made once per CN)."""
        context = self._contexts.get(peer.common_name)
        if context is None:
            # refusal() let the peer through, so its role is the one its name has.
            crt, pem = self._mint(self._clients, str(peer.role), peer.common_name)
            context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=self._trust)
            context.load_cert_chain(crt, pem)
            self._contexts[peer.common_name] = context
        return context

    def close(self) -> None:
        """Remove the folder and everything in it."""
        shutil.rmtree(self._dir, ignore_errors=True)


def public_address(endpoint: str) -> tuple[str, int]:
    """(host, port) of a ``tls/HOST:PORT`` endpoint (``tls/[::]:7447`` too).

    Raises:
        SecurityError: not a tls/ endpoint with a host and a port.
    """
    proto, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].rpartition(":")
    if proto != "tls" or not host or not port.isdigit():
        raise SecurityError(f"the router's gateway listens on tls/HOST:PORT, not {endpoint!r}")
    return host.strip("[]"), int(port)


@dataclass(eq=False)
class _Pipe:
    """One client piped to the inner router: both transports, so that either can be cut."""

    peer: Peer
    ends: list[asyncio.StreamWriter] = field(default_factory=list)

    def cut(self) -> None:
        """Abort both ends at once (the Zenoh router then ends that session)."""
        for writer in self.ends:
            writer.transport.abort()


def server_context(tls: TlsFiles) -> ssl.SSLContext:
    """The gateway's side of the clients' TLS: the router's certificate, the fleet CA, and a
    client certificate required.

    Raises:
        SecurityError: a file cannot be read or the key does not match.
    """
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH, cafile=tls.ca)
    try:
        context.load_cert_chain(tls.cert, tls.key)
    except (OSError, ssl.SSLError) as exc:
        raise SecurityError(f"cannot load the router's certificate {tls.cert}: {exc}") from None
    context.verify_mode = ssl.CERT_REQUIRED
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    # No session tickets: a resumed session would skip the certificate checks (and the CRL).
    context.options |= ssl.OP_NO_TICKET
    context.num_tickets = 0
    return context


class Gateway:
    """The gateway in front of the inner Zenoh router (use in a ``with`` block, once the inner
    router listens): accepts on ``listen``, checks every client, pipes it through."""

    def __init__(self, listen: tuple[str, ...], tls: TlsFiles, crl: Path) -> None:
        """
        Args:
            listen: the router's public endpoints (``tls/HOST:PORT``).
            tls: the router's TLS files (fleet CA, its certificate and key).
            crl: the fleet CRL file (may be absent).

        Raises:
            SecurityError: a bad endpoint, unreadable TLS files, or a CRL that does not verify.
        """
        self.listen = listen
        self._addresses = [public_address(e) for e in listen]
        self._tls = tls
        self._context = server_context(tls)
        self.crl = RevocationList(crl, tls.ca)
        self._inner: InnerHop | None = None
        self._throttle = LogThrottle()
        self._pipes: set[_Pipe] = set()
        self._clients = 0  # connections in handshake or piped (the loop's thread only)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._failure: str | None = None
        self._thread = threading.Thread(target=self._run, name="fleet-gateway", daemon=True)

    def __enter__(self) -> Gateway:
        """Start listening.

        Raises:
            SecurityError: an endpoint cannot be listened on.
        """
        self._inner = InnerHop()
        self._thread.start()
        if not self._ready.wait(_HANDSHAKE_S) or self._failure is not None:
            self.__exit__(None, None, None)
            raise SecurityError(self._failure or "the router's gateway did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._stopping is not None:
            with contextlib.suppress(RuntimeError):  # the loop has ended already
                self._loop.call_soon_threadsafe(self._stopping.set)
        if self._thread.is_alive():
            self._thread.join(_STOP_S)
        if self._inner is not None:
            self._inner.close()

    @property
    def inner(self) -> InnerHop:
        """The inner hop (once entered)."""
        if self._inner is None:
            raise SecurityError("the router's gateway is not started")
        return self._inner

    def behind(self, settings: ZenohSettings) -> ZenohSettings:
        """The inner router's settings: ``settings`` listening on 127.0.0.1 only, with the
        inner hop's TLS (:meth:`InnerHop.router_tls`)."""
        tls = self.inner.router_tls(self._tls, mesh=bool(settings.connect))
        return settings.model_copy(update={"listen": (self.inner.endpoint,), "tls": tls})

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop.set_exception_handler(self._loop_error)
        self._stopping = asyncio.Event()
        servers: list[asyncio.Server] = []
        try:
            for host, port in self._addresses:
                servers.append(await asyncio.start_server(self._accept, host, port))
        except OSError as exc:
            self._failure = f"the router's gateway cannot listen on {list(self.listen)}: {exc}"
        self._ready.set()
        if self._failure is None:
            watch = asyncio.create_task(self._watch())
            watch.add_done_callback(self._watch_ended)
            await self._stopping.wait()
            watch.cancel()
        for server in servers:
            server.close()
        for pipe in list(self._pipes):
            pipe.cut()

    def _watch_ended(self, task: asyncio.Task[None]) -> None:
        """The CRL watch must not die quietly: revocation would freeze while clients are
        served. If it failed, log it and stop the gateway (fail closed: no client is served)."""
        if task.cancelled() or self._stopping is None or self._stopping.is_set():
            return
        log.error("gateway: the CRL watch failed (%r): stopping the gateway", task.exception())
        self._stopping.set()

    async def _watch(self) -> None:
        """Every CRL_POLL_S: cut the pipes of newly revoked serials; flush held-back counts."""
        while self._stopping is not None and not self._stopping.is_set():
            await asyncio.sleep(CRL_POLL_S)
            revoked = self.crl.poll()
            for pipe in [p for p in self._pipes if p.peer.serial in revoked]:
                log.warning(
                    "closed the live session of %r (serial %x): revoked",
                    pipe.peer.common_name,
                    pipe.peer.serial,
                )
                pipe.cut()
            for who, count in self._throttle.due():
                log.warning("refused %s %d more times", who, count)

    def _loop_error(self, _loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """An error of the loop, in one line: asyncio's default handler prints a traceback.
        (A failed client handshake never comes here: asyncio drops those, as OSErrors.)"""
        log.error("gateway: %s: %r", context.get("message"), context.get("exception"))

    def _refuse(self, peer: Peer, why: str) -> None:
        self._refuse_line(repr(peer.common_name), why)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """A new TCP connection: at most _MAX_CLIENTS in handshake or piped at once (a flood of
        connections must not take the process's file descriptors, Zenoh's included); the TLS
        handshake here, so that a failed one is logged (throttled per address)."""
        address = str((writer.get_extra_info("peername") or ("?",))[0])
        if self._clients >= _MAX_CLIENTS:
            self._refuse_line(address, f"{self._clients} clients at once already")
            writer.transport.abort()
            return
        self._clients += 1
        try:
            try:
                await writer.start_tls(self._context, ssl_handshake_timeout=_HANDSHAKE_S)
            except OSError as exc:  # ssl.SSLError and TimeoutError are OSErrors
                self._refuse_line(address, f"TLS handshake failed: {exc}")
                writer.transport.abort()
                return
            await self._serve(reader, writer)
        finally:
            self._clients -= 1

    def _refuse_line(self, who: str, why: str) -> None:
        """One refusal, logged at most once a second per ``who`` with the count since."""
        count = self._throttle.hit(who)
        if count is not None:
            more = f" ({count} attempts since the last such line)" if count > 1 else ""
            log.warning("refused a client (%s): %s%s", who, why, more)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        ssl_object = writer.get_extra_info("ssl_object")
        der = ssl_object.getpeercert(binary_form=True) if ssl_object is not None else None
        if der is None:  # CERT_REQUIRED makes this unreachable; a guard all the same
            writer.transport.abort()
            return
        try:
            peer = Peer.from_der(der)
        except ValueError:  # the handshake verified it against the CA: not expected
            writer.transport.abort()
            return
        why = refusal(peer, self.crl.serials)
        if why is not None:
            self._refuse(peer, why)
            writer.transport.abort()
            return
        pipe = _Pipe(peer, [writer])
        self._pipes.add(pipe)
        try:
            try:
                context = self.inner.client_context(peer)
                inner_reader, inner_writer = await asyncio.wait_for(
                    asyncio.open_connection(
                        "127.0.0.1", self.inner.port, ssl=context, server_hostname="127.0.0.1"
                    ),
                    _HANDSHAKE_S,
                )
            except (OSError, ValueError) as exc:  # ssl.SSLError and TimeoutError are OSErrors
                log.error("cannot reach the inner router for %r: %s", peer.common_name, exc)
                return
            pipe.ends.append(inner_writer)
            await asyncio.gather(_pump(reader, inner_writer), _pump(inner_reader, writer))
        finally:
            self._pipes.discard(pipe)
            pipe.cut()


async def _pump(source: asyncio.StreamReader, sink: asyncio.StreamWriter) -> None:
    """Copy ``source`` to ``sink`` until either side ends; then close ``sink``."""
    try:
        while data := await source.read(_CHUNK_BYTES):
            sink.write(data)
            await sink.drain()
    except OSError:
        pass  # a side went away (or was cut): the pipe ends
    finally:
        # The other side's last bytes (a Zenoh close and its reason) go out before the end;
        # abort only if they cannot within _FLUSH_S.
        sink.close()
        try:
            await asyncio.wait_for(sink.wait_closed(), _FLUSH_S)
        except (OSError, TimeoutError):
            sink.transport.abort()
