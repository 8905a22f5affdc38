"""Network namespaces for runs that cut a robot off the network (``fleet bench faults``
``link-down``, ``tests/deploy``): the ``ip`` (iproute2) helpers, a probe that says why namespaces
cannot be made here, one robot's namespace and a process group that starts children inside it.

:func:`robot_netns` makes, for one robot, a namespace ``fleet<tag>r<id>`` (``tag``: this process's
PID and a counter, so names are unique per process and per use) joined to the caller's namespace
by two veth pairs with addresses from 198.18.0.0/15 (the benchmarking range, RFC 2544), one /29
per namespace:

- the robot's LAN link (``lan0`` inside): the router's side ``.1``, the robot's ``.2``;
- its "serial cable" to the simulator (``ser0`` inside), outside the LAN as a real Pioneer's
  cable is: the simulator's side ``.5``, the robot's ``.6``.

So setting the LAN link down (:meth:`RobotNetns.set_lan`) partitions the robot's laptop from the
router and everyone else, while its agent still talks to its robot. Everything made is removed
when the ``with`` block ends, also on errors; processes left inside the namespace (only this
process's own children can be there) are killed by PID first, so that none outlives it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import logging
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from fleet.runner.errors import RunError
from fleet.runner.processes import ProcessGroup

__all__ = ["NetnsGroup", "RobotNetns", "ip", "robot_netns", "unavailable_reason"]

log = logging.getLogger(__name__)

NETWORK = ipaddress.IPv4Network("198.18.0.0/15")
_SLOT = 8  # addresses per namespace: two /30s
_IP_TIMEOUT_S = 20.0
_COUNTER = itertools.count()


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``ip ARGS`` (iproute2), output captured.

    Raises:
        RunError: with ``check``, ``ip`` failed (its message) or did not finish in 20 s.
    """
    try:
        done = subprocess.run(
            ["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        if not check:
            return subprocess.CompletedProcess(["ip", *args], 1, "", str(exc))
        raise RunError(f"ip {' '.join(args)}: {exc}") from None
    if check and done.returncode != 0:
        raise RunError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done


def unavailable_reason(probe: str | None = None) -> str | None:
    """Why network namespaces and veth pairs cannot be made here, or None when they can.

    Tried for real: a throwaway namespace ``probe`` (default ``fleet<pid>probe``) with a veth
    pair inside it, removed again.
    """
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2) on this machine"
    probe = probe or f"fleet{os.getpid()}probe"
    made = ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    try:
        veth = ip(
            "-n", probe, "link", "add", "x0", "type", "veth", "peer", "name", "x1", check=False
        )
        if veth.returncode != 0:
            return f"cannot create a veth pair: {veth.stderr.strip()}"
    finally:
        ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class RobotNetns:
    """One robot's network namespace, as :func:`robot_netns` made it.

    Attributes:
        robot_id: whose agent runs inside.
        namespace: the namespace's name (``ip netns``).
        lan_dev: the robot's LAN device inside the namespace.
        lan_host: the router's address on the LAN link (caller's side).
        lan_addr: the robot's address on the LAN link.
        serial_dev: the robot's serial-cable device inside the namespace.
        serial_host: the simulator's address on the serial link (caller's side).
        serial_addr: the robot's address on the serial link.
        outer_devs: the caller's ends of the two veth pairs.
    """

    robot_id: int
    namespace: str
    lan_dev: str
    lan_host: str
    lan_addr: str
    serial_dev: str
    serial_host: str
    serial_addr: str
    outer_devs: tuple[str, str]

    def set_lan(self, up: bool) -> None:
        """Set the robot's LAN link up or down (its end, inside the namespace).

        Raises:
            RunError: ``ip`` failed.
        """
        ip("-n", self.namespace, "link", "set", self.lan_dev, "up" if up else "down")


def _used_slots() -> set[int]:
    """The /29 slots of :data:`NETWORK` that already have an address in this namespace."""
    shown = ip("-o", "-4", "addr", "show", check=False).stdout
    used = set()
    for line in shown.splitlines():
        fields = line.split()
        if "inet" not in fields or fields.index("inet") + 1 >= len(fields):
            continue
        try:
            addr = ipaddress.IPv4Interface(fields[fields.index("inet") + 1]).ip
        except ValueError:
            continue
        if addr in NETWORK:
            used.add((int(addr) - int(NETWORK.network_address)) // _SLOT)
    return used


def _free_slot(seed: int) -> int:
    """A /29 slot with no address in use, the first free one from ``seed`` on.

    Raises:
        RunError: every slot is in use.
    """
    n = NETWORK.num_addresses // _SLOT
    used = _used_slots()
    for k in range(n):
        slot = (seed + k) % n
        if slot not in used:
            return slot
    raise RunError(f"no free /29 left in {NETWORK}")


def _kill_inside(namespace: str) -> None:
    """SIGKILL the processes still inside ``namespace`` (this process's children), by PID."""
    listed = ip("netns", "pids", namespace, check=False).stdout.split()
    for pid in (int(p) for p in listed if p.isdigit()):
        log.warning("process %d still in namespace %s: killing it", pid, namespace)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _teardown(link: RobotNetns) -> None:
    _kill_inside(link.namespace)
    ip("netns", "del", link.namespace, check=False)
    # Deleting the namespace destroys the veth pairs; these are for a half-made one.
    for dev in link.outer_devs:
        ip("link", "del", dev, check=False)


@contextlib.contextmanager
def robot_netns(robot_id: int) -> Iterator[RobotNetns]:
    """Make robot ``robot_id``'s namespace and veth pairs (module docstring); remove them after.

    Raises:
        RunError: something could not be made (``ip``'s message); what was made is removed.
    """
    tag = f"{os.getpid()}{next(_COUNTER)}"
    slot = _free_slot(int(tag))
    base = int(NETWORK.network_address) + slot * _SLOT
    addr = [str(ipaddress.IPv4Address(base + k)) for k in range(_SLOT)]
    link = RobotNetns(
        robot_id,
        f"fleet{tag}r{robot_id}",
        "lan0",
        addr[1],
        addr[2],
        "ser0",
        addr[5],
        addr[6],
        (f"fl{tag}L", f"fl{tag}S"),
    )
    ns = link.namespace
    try:
        ip("netns", "add", ns)
        ip("-n", ns, "link", "set", "lo", "up")
        pairs = (
            (link.outer_devs[0], link.lan_dev, link.lan_host, link.lan_addr),
            (link.outer_devs[1], link.serial_dev, link.serial_host, link.serial_addr),
        )
        for outer, inner, host, mine in pairs:
            ip("link", "add", outer, "type", "veth", "peer", "name", inner, "netns", ns)
            ip("addr", "add", f"{host}/30", "dev", outer)
            ip("link", "set", outer, "up")
            ip("-n", ns, "addr", "add", f"{mine}/30", "dev", inner)
            ip("-n", ns, "link", "set", inner, "up")
        log.info(
            "robot %d: namespace %s, LAN %s-%s, serial %s-%s",
            robot_id,
            ns,
            link.lan_host,
            link.lan_addr,
            link.serial_host,
            link.serial_addr,
        )
        yield link
    finally:
        _teardown(link)


class NetnsGroup(ProcessGroup):
    """A :class:`ProcessGroup` whose children named in ``namespaces`` run inside that network
    namespace (``ip netns exec NS python -m fleet.cli ...``), restarts included.

    ``ip netns exec`` execs the command in the same process, so the child's PID is the
    program's own and it still dies with its parent (``PR_SET_PDEATHSIG``).
    """

    def __init__(self, log_dir: Path, namespaces: Mapping[str, str]) -> None:
        super().__init__(log_dir)
        self.namespaces = dict(namespaces)

    def _argv(self, name: str, args: list[str]) -> list[str]:
        namespace = self.namespaces.get(name)
        argv = super()._argv(name, args)
        return argv if namespace is None else ["ip", "netns", "exec", namespace, *argv]
