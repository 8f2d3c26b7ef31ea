"""Zenoh configuration from the JSON5 files in ``deploy/zenoh/`` plus command-line overrides.

``load_config`` parses a file with zenoh's own parser (zenoh 1.10 keys; unknown keys are an
error), applies overrides (mode, listen and connect endpoints, username/password), and refuses
a configuration that would scout (multicast or gossip enabled) unless told otherwise: nothing
on prong discovers peers, every endpoint is explicit.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

ZENOH_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
SIM_CONFIG = ZENOH_DIR / "sim.json5"
MODES = ("peer", "client", "router")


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
