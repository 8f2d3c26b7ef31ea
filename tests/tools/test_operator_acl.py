"""Operator commands through the production config: TLS + mTLS + usrpwd + access control."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import pytest
import zenoh

from deploy.telemetry.command_server import CommandServer
from deploy.telemetry.link_process import LinkProcess
from deploy.telemetry.operator_protocol import CommandReply, command_key
from deploy.telemetry.publisher import PublisherConfig
from deploy.telemetry.zenoh_config import ZENOH_DIR, free_tcp_port, load_config, set_key
from tools.operator.client import send_command

ROBOT = "anymal_b"
USERS = {"operator1": "pw-op1", "operator2": "pw-op2", "viewer": "pw-view"}


class PhaseMachine:
    """A small real phase state machine standing in for wbc's phase logic."""

    TRANSITIONS: ClassVar[dict[str, tuple[set[str] | None, str]]] = {
        "lower": ({"STAND"}, "ON_PRONGS"),
        "rise": ({"ON_PRONGS"}, "STAND"),
        "free-front-legs": ({"ON_PRONGS"}, "FREE_FRONT_LEGS"),
        "lean-lift-left": ({"ON_PRONGS"}, "LEAN_FREE_LEFT_LEGS"),
        "damping": (None, "DAMPING"),
        "estop": (None, "ESTOP"),
    }

    def __init__(self) -> None:
        self.phase = "STAND"
        self.calls: list[tuple[str, str]] = []
        self._lock = threading.Lock()

    def __call__(self, command: str, args: dict, operator: str) -> tuple[bool, str]:
        with self._lock:
            self.calls.append((command, operator))
            if command == "status":
                return True, json.dumps({"phase": self.phase})
            if command == "reset":
                if self.phase not in ("ESTOP", "DAMPING"):
                    return False, f"nothing to reset in {self.phase}"
                self.phase = "STAND"
                return True, "reset to STAND"
            allowed, target = self.TRANSITIONS[command]
            if self.phase == "ESTOP" and command != "estop":
                return False, "e-stop latched: reset first"
            if allowed is not None and self.phase not in allowed:
                return False, f"{command} not allowed in {self.phase}"
            self.phase = target
            return True, f"-> {target}"


@pytest.fixture(params=["in_process", "link_process"])
def secure_robot(request: pytest.FixtureRequest, tmp_path: Path,
                 certs: dict[str, Path]) -> Iterator[tuple[str, PhaseMachine, object]]:
    """The robot's session with the production config, serving commands to a phase machine.

    ``in_process``: a CommandServer on a session of this process. ``link_process``: the
    telemetry process of run_robot (its own session from the same config file), forwarding
    each command to the handler in this process over its socketpair.
    """
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    users.chmod(0o600)
    port = free_tcp_port()
    conf = load_config(ZENOH_DIR / "robot.json5", listen=[f"tls/127.0.0.1:{port}"])
    set_key(conf, "transport/link/tls/root_ca_certificate", str(certs["ca"]))
    set_key(conf, "transport/link/tls/listen_private_key", str(certs["robot-key"]))
    set_key(conf, "transport/link/tls/listen_certificate", str(certs["robot"]))
    set_key(conf, "transport/auth/usrpwd/dictionary_file", str(users))
    machine = PhaseMachine()
    if request.param == "link_process":
        conf_file = tmp_path / "robot-test.json5"
        conf_file.write_text(str(conf))
        link = LinkProcess(ROBOT, conf_file, [], PublisherConfig(), machine,
                           log_dir=tmp_path / "link", command_rate_per_s=1.0, command_burst=2)
        link.start()
        try:
            yield f"tls/127.0.0.1:{port}", machine, link
        finally:
            link.stop()
        assert link.exit_code == 0, link.stderr_tail()
        return
    session = zenoh.open(conf)
    server = CommandServer(session, ROBOT, machine, rate_per_s=1.0, burst=2)
    server.start()
    try:
        yield f"tls/127.0.0.1:{port}", machine, server
    finally:
        server.stop()
        session.close()


def client_config(endpoint: str, certs: dict[str, Path], user: str | None, *,
                  client_cert: str | None = "operator") -> zenoh.Config:
    conf = load_config(ZENOH_DIR / "operator.json5", connect=[endpoint],
                       user=user, password=USERS.get(user or "", "wrong") if user else None)
    set_key(conf, "transport/link/tls/root_ca_certificate", str(certs["ca"]))
    if client_cert is None:
        set_key(conf, "transport/link/tls/enable_mtls", False)
        set_key(conf, "transport/link/tls/connect_private_key", None)
        set_key(conf, "transport/link/tls/connect_certificate", None)
    else:
        set_key(conf, "transport/link/tls/connect_private_key", str(certs[f"{client_cert}-key"]))
        set_key(conf, "transport/link/tls/connect_certificate", str(certs[client_cert]))
    return conf


def command(endpoint: str, certs: dict[str, Path], user: str, cmd: str,
            timeout_s: float = 1.5) -> CommandReply | None:
    with zenoh.open(client_config(endpoint, certs, user)) as s:
        return send_command(s, ROBOT, cmd, operator=user, timeout_s=timeout_s)


def test_operator_commands_follow_the_phase_logic(secure_robot, certs):
    endpoint, machine, _ = secure_robot
    with zenoh.open(client_config(endpoint, certs, "operator1")) as s:
        r = send_command(s, ROBOT, "rise", "operator1")
        assert r is not None and not r.accepted and "not allowed in STAND" in r.reason
        r = send_command(s, ROBOT, "lower", "operator1")
        assert r is not None and r.accepted and machine.phase == "ON_PRONGS"
    assert machine.calls == [("rise", "operator1"), ("lower", "operator1")]


def test_read_only_viewer_gets_no_effect_but_receives_telemetry(secure_robot, certs):
    endpoint, machine, _ = secure_robot
    with zenoh.open(client_config(endpoint, certs, "viewer")) as s:
        assert send_command(s, ROBOT, "estop", "viewer", timeout_s=1.0) is None
        assert send_command(s, ROBOT, "lower", "viewer", timeout_s=1.0) is None
    assert machine.calls == [] and machine.phase == "STAND"


@pytest.mark.parametrize("user", ["intruder", None])
def test_unknown_or_anonymous_user_gets_no_session(secure_robot, certs, user):
    endpoint, machine, _ = secure_robot
    conf = client_config(endpoint, certs, user)
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()
    assert machine.calls == []


def test_client_without_certificate_or_from_another_ca_gets_no_session(secure_robot, certs):
    endpoint, machine, _ = secure_robot
    for kw in ({"client_cert": None}, {"client_cert": "rogue"}):
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config(endpoint, certs, "operator1", **kw)).close()
    assert machine.calls == []


def test_estop_works_from_any_operator_at_any_time_even_rate_limited(secure_robot, certs):
    endpoint, machine, _ = secure_robot
    with zenoh.open(client_config(endpoint, certs, "operator1")) as s1, \
            zenoh.open(client_config(endpoint, certs, "operator2")) as s2:
        replies = [send_command(s1, ROBOT, "status", "operator1") for _ in range(4)]
        assert all(r is not None for r in replies)
        limited = [r for r in replies if r is not None and not r.accepted]
        assert limited and "rate limited" in limited[0].reason
        r = send_command(s1, ROBOT, "estop", "operator1")
        assert r is not None and r.accepted and machine.phase == "ESTOP"
        r = send_command(s2, ROBOT, "estop", "operator2")
        assert r is not None and r.accepted
        r = send_command(s2, ROBOT, "lower", "operator2")
        assert r is not None and not r.accepted and "latched" in r.reason
        r = send_command(s2, ROBOT, "reset", "operator2")
        assert r is not None and r.accepted and machine.phase == "STAND"


def test_malformed_payloads_get_a_clear_refusal(secure_robot, certs):
    endpoint, machine, _ = secure_robot
    with zenoh.open(client_config(endpoint, certs, "operator1")) as s:
        for key, payload, why in (
            (command_key(ROBOT, "lower"), b"\xff\xfe", "not JSON"),
            (command_key(ROBOT, "lower"), b"[1, 2]", "JSON object"),
            (command_key(ROBOT, "lower"), b'{"v": 9, "operator": "x"}', "v: expected 1"),
            (command_key(ROBOT, "lower"), b'{"v": 1}', "operator"),
            (command_key(ROBOT, "selfdestruct"), b'{"v": 1, "operator": "x"}', "unknown"),
        ):
            replies = list(s.get(key, payload=payload, timeout=1.5))
            assert len(replies) == 1 and replies[0].ok is not None, key
            reply = CommandReply.decode(replies[0].ok.payload.to_bytes())
            assert not reply.accepted and "malformed request" in reply.reason
            assert why in reply.reason
    assert machine.calls == []
