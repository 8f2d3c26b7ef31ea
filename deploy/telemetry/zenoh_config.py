"""Zenoh configuration from the JSON5 files in ``deploy/zenoh/`` plus command-line overrides.

``load_config`` parses a file with zenoh's own parser (zenoh 1.10 keys; unknown keys are an
error), applies overrides (mode, listen and connect endpoints, username/password), and refuses
a configuration that would scout (multicast or gossip enabled) unless told otherwise: nothing
on prong discovers peers, every endpoint is explicit. ``load_client_config`` is the same for
the viewer and the operator CLI, which connect to :data:`DEFAULT_ROBOT_ENDPOINT` unless told
otherwise. The small helpers below (:func:`endpoints`, :func:`subscriber_matches`, free
loopback ports) are shared by the robot process, the telemetry process and the tools.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

ZENOH_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
SIM_CONFIG = ZENOH_DIR / "sim.json5"
MODES = ("peer", "client", "router")
DEFAULT_ROBOT_ENDPOINT = "tcp/127.0.0.1:7447"
"""The robot process's default Zenoh listen endpoint (the listen endpoint of
``deploy/zenoh/sim.json5``), and so where ``python -m tools.viewer`` and
``python -m tools.operator`` connect when neither ``--connect`` nor their ``--config`` file
names an endpoint."""


class ZenohConfigError(ValueError):
    """A Zenoh configuration file or override is invalid (the message names file and key)."""


def load_config(path: str | Path | None = None, *, mode: str | None = None,
                listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                user: str | None = None, password: str | None = None,
                allow_scouting: bool = False) -> zenoh.Config:
    """Load a Zenoh configuration and apply overrides.

    Args:
        path: JSON5 file; default ``deploy/zenoh/sim.json5``.
        mode: ``"peer"``, ``"client"`` or ``"router"`` (overrides the file).
        listen: Listen endpoints such as ``tcp/127.0.0.1:7447`` (replace the file's).
        connect: Connect endpoints (replace the file's).
        user: Username for zenoh's usrpwd authentication (with ``password``).
        password: Its password.
        allow_scouting: Accept a file with multicast scouting or gossip enabled.

    Raises:
        ZenohConfigError: unreadable file, unknown key, bad override, or scouting enabled.
    """
    p = Path(path) if path is not None else SIM_CONFIG
    try:
        text = p.read_text()
    except OSError as exc:
        raise ZenohConfigError(f"cannot read Zenoh config {p}: {exc}") from exc
    try:
        conf = zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{p}: not a valid zenoh 1.10 configuration: {exc}") from exc
    try:
        if mode is not None:
            if mode not in MODES:
                raise ZenohConfigError(f"mode: expected one of {MODES}, got {mode!r}")
            conf.insert_json5("mode", json.dumps(mode))
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if (user is None) != (password is None):
            raise ZenohConfigError("transport/auth/usrpwd: give both user and password")
        if user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{p}: override rejected: {exc}") from exc
    if not allow_scouting:
        for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
            if json.loads(conf.get_json(key)) is not False:
                raise ZenohConfigError(f"{p}: {key} must be false (prong never scouts; "
                                       "give explicit endpoints)")
    return conf


def set_key(conf: zenoh.Config, key: str, value: object) -> None:
    """Set one configuration key (slash-separated path) to a JSON-serialisable value."""
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{key}: rejected by zenoh: {exc}") from exc


def free_tcp_port() -> int:
    """Return a TCP port on 127.0.0.1 that is free now (for tests and local tools)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def tcp_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>``."""
    return f"tcp/{host}:{port}"


def endpoints(conf: zenoh.Config, which: str) -> list[str]:
    """The ``listen`` or ``connect`` endpoints of ``conf``, in order.

    The per-mode form (``{router: [...], peer: [...]}``) is flattened.

    Raises:
        ValueError: ``which`` is neither ``"listen"`` nor ``"connect"``.
    """
    if which not in ("listen", "connect"):
        raise ValueError(f"which: expected 'listen' or 'connect', got {which!r}")
    value = json.loads(conf.get_json(f"{which}/endpoints"))
    if isinstance(value, dict):
        return [str(e) for v in value.values() for e in v]
    return [str(e) for e in value or []]


def load_client_config(path: str | Path | None = None, *, mode: str = "client",
                       connect: Sequence[str] | None = None, user: str | None = None,
                       password: str | None = None) -> zenoh.Config:
    """Configuration of a viewer or operator session: it connects, it does not listen.

    Args:
        path: JSON5 file; default ``deploy/zenoh/sim.json5``.
        mode: ``"client"`` (default) or ``"peer"``.
        connect: Endpoints of the robot. ``None``: the file's connect endpoints, or
            :data:`DEFAULT_ROBOT_ENDPOINT` when the file has none (``sim.json5``).
        user: Username for usrpwd authentication (with ``password``).
        password: Its password.

    Raises:
        ZenohConfigError: as :func:`load_config`.
    """
    conf = load_config(path, mode=mode, connect=connect, listen=[], user=user,
                       password=password)
    if connect is None and not endpoints(conf, "connect"):
        set_key(conf, "connect/endpoints", [DEFAULT_ROBOT_ENDPOINT])
    return conf


def subscriber_matches(publisher: Any) -> bool:
    """Whether a subscriber matches ``publisher`` (zenoh 1.10: ``matching_status.matching``).

    zenoh's stub types ``matching_status`` as bool; at run time it is a MatchingStatus.
    """
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))
