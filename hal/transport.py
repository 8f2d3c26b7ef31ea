"""Build python-can buses from the robot description, for one interface chosen by configuration.

The entry point (``deploy/run_robot``, ``python -m hal.sim``, a test) calls :func:`open_buses` once
and injects the resulting ``{bus name: can.BusABC}`` into the driver or the sim bank. Nothing in
:mod:`hal` opens a bus by itself.

Interfaces:

``socketcan``
    The robot: the description's bus names are the kernel interfaces (``can0``...); on a
    developer's Linux box, ``vcan0``... via ``channel_prefix="v"``. :func:`check_socketcan` tells
    what is missing or down before anything starts.
``virtual``
    In-process (threads): channel ``<prefix><bus name>``; give each test its own prefix.
``udp_multicast``
    Across processes, **only inside a private network namespace** (its multicast would leave the
    machine from the root namespace, so :func:`open_buses` refuses there). One IPv4 group and
    one UDP port per bus (``239.74.163.<10+i>``, port ``udp_port + i``: Linux delivers every
    group joined on a port to each socket bound to it), receive buffer raised with
    ``SO_RCVBUFFORCE`` (the default holds only 256 datagrams). Every udp_multicast bus also
    receives its own frames: the driver and the bank ignore frames of the kind they send.
"""

from __future__ import annotations

import contextlib
import logging
import socket
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import can

from hal.description import RobotDescription
from hal.errors import BusError

log = logging.getLogger(__name__)

Interface = Literal["socketcan", "virtual", "udp_multicast"]
INTERFACES: tuple[str, ...] = ("socketcan", "virtual", "udp_multicast")

UDP_GROUP_PREFIX = "239.74.163."
UDP_PORT = 43113
RCVBUF_BYTES = 8 * 1024 * 1024


@dataclass(frozen=True)
class TransportConfig:
    """How to reach the CAN buses.

    Attributes:
        interface: ``socketcan``, ``virtual`` or ``udp_multicast``.
        channel_prefix: Prepended to each bus name (virtual: make channels unique per run;
            socketcan: ``"v"`` maps can0 -> vcan0).
        udp_port: UDP port of the first bus's multicast group (bus ``i`` uses ``udp_port + i``).
        fd: Open the buses as CAN FD.
        rcvbuf_bytes: Receive buffer for udp_multicast sockets [bytes].
    """

    interface: Interface = "virtual"
    channel_prefix: str = ""
    udp_port: int = UDP_PORT
    fd: bool = False
    rcvbuf_bytes: int = RCVBUF_BYTES

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise BusError(f"unknown CAN interface {self.interface!r} (one of {INTERFACES})")


def channel_for(cfg: TransportConfig, bus_name: str, index: int) -> str:
    """Channel string of one bus for the configured interface."""
    if cfg.interface == "udp_multicast":
        return f"{UDP_GROUP_PREFIX}{10 + index}"
    return f"{cfg.channel_prefix}{bus_name}"


def in_private_network_namespace() -> bool:
    """Tell whether multicast from this process cannot leave the machine.

    True when every IPv4 and IPv6 route of this process's network namespace goes through
    the loopback device (the namespaces of :mod:`hal.netns`); the root namespace has routes
    through real interfaces. (``/proc/1/ns/net`` is not readable in every sandbox, so the
    namespace identity is not compared.)
    """
    try:
        v4 = Path("/proc/self/net/route").read_text().splitlines()[1:]
        v6 = Path("/proc/self/net/ipv6_route").read_text().splitlines()
    except OSError:
        return False
    devices = {line.split()[0] for line in v4 if line.strip()}
    devices |= {line.split()[-1] for line in v6 if line.strip()}
    return devices <= {"lo"}


def check_socketcan(desc: RobotDescription, prefix: str = "") -> list[str]:
    """Problems that keep the robot's SocketCAN interfaces from working; empty if all is well."""
    problems: list[str] = []
    if not hasattr(socket, "AF_CAN"):
        return ["this Python has no AF_CAN support"]
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
    except OSError as exc:
        return [f"the kernel has no SocketCAN (AF_CAN socket failed: {exc}); load can, can_raw"]
    for b in desc.can.buses:
        name = f"{prefix}{b.name}"
        state = Path(f"/sys/class/net/{name}/operstate")
        if not state.exists():
            problems.append(f"CAN interface {name} does not exist "
                            "(bring it up with deploy/setup_can.sh)")
            continue
        flags = int(Path(f"/sys/class/net/{name}/flags").read_text(), 16)
        if not flags & 0x1:
            problems.append(f"CAN interface {name} is down: ip link set {name} up type can "
                            f"bitrate {desc.can.bitrate_bps}")
    return problems


def open_buses(desc: RobotDescription, cfg: TransportConfig) -> dict[str, can.BusABC]:
    """Open one python-can bus per bus of the description.

    Raises:
        BusError: the interface is missing, down, or not allowed here (udp_multicast in the root
            network namespace). Buses already opened are shut down first.
    """
    if cfg.interface == "udp_multicast" and not in_private_network_namespace():
        raise BusError("udp_multicast is only allowed inside a private network namespace "
                       "(its multicast leaves the machine from the root namespace); run under "
                       "`ip netns exec NAME ...` (see hal.netns)")
    if cfg.interface == "socketcan":
        problems = check_socketcan(desc, cfg.channel_prefix)
        if problems:
            raise BusError("SocketCAN not ready: " + "; ".join(problems))
    buses: dict[str, can.BusABC] = {}
    try:
        for i, b in enumerate(desc.can.buses):
            buses[b.name] = _open_one(cfg, channel_for(cfg, b.name, i), cfg.udp_port + i)
    except Exception:
        close_buses(buses)
        raise
    return buses


def _open_one(cfg: TransportConfig, channel: str, udp_port: int) -> can.BusABC:
    try:
        if cfg.interface == "virtual":
            proto = can.CanProtocol.CAN_FD if cfg.fd else can.CanProtocol.CAN_20
            return can.Bus(interface="virtual", channel=channel, ignore_config=True,
                           receive_own_messages=False, protocol=proto)
        if cfg.interface == "udp_multicast":
            bus = can.Bus(interface="udp_multicast", channel=channel, port=udp_port,
                          hop_limit=1, fd=cfg.fd, ignore_config=True)
            _raise_rcvbuf(bus, cfg.rcvbuf_bytes)
            return bus
        return can.Bus(interface="socketcan", channel=channel, fd=cfg.fd, ignore_config=True)
    except (can.CanError, OSError) as exc:
        raise BusError(f"cannot open {cfg.interface} bus {channel}: {exc}") from exc


def _raise_rcvbuf(bus: can.BusABC, nbytes: int) -> None:
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None:
        return
    opt = getattr(socket, "SO_RCVBUFFORCE", 33)
    try:
        sock.setsockopt(socket.SOL_SOCKET, opt, nbytes)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
        log.warning("SO_RCVBUFFORCE not permitted (not root?): receive buffer capped by "
                    "net.core.rmem_max; frames may be lost under load")


def close_buses(buses: Mapping[str, can.BusABC]) -> None:
    """Shut every bus down (idempotent, never raises)."""
    for b in buses.values():
        with contextlib.suppress(Exception):
            b.shutdown()
