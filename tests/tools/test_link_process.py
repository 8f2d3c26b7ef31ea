"""The telemetry process: lifetime, drop accounting across the ring, command forwarding."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest
import zenoh

from deploy.telemetry.link_process import LinkProcess, LinkProcessError
from deploy.telemetry.packing import RingSizes
from deploy.telemetry.publisher import PublisherConfig
from deploy.telemetry.zenoh_config import free_tcp_port, load_config, tcp_endpoint
from hal.exit_codes import EXIT_RUNTIME_FAULT
from tools.operator.client import send_command
from tools.synthetic_telemetry import SyntheticTelemetry

ROBOT = "anymal_b"
REPO = Path(__file__).resolve().parents[2]


def _dims(desc):
    n = desc.n_joints
    return (7 + n, 6 + n, n)


@pytest.fixture
def make_link(tmp_path, anymal):
    made: list[LinkProcess] = []

    def make(handler=None, poll_period_s=0.002, **kw):
        kw.setdefault("ring_sizes", RingSizes(state_slots=64))
        link = LinkProcess(ROBOT, None, [tcp_endpoint(free_tcp_port())],
                           PublisherConfig(dims=_dims(anymal), poll_period_s=poll_period_s),
                           handler,
                           log_dir=tmp_path / f"link{len(made)}", **kw)
        made.append(link)
        return link

    yield make
    for link in made:  # also on failure: no child outlives the test
        link.stop(timeout_s=10.0)
        if link.exit_code is None and link.proc is not None:
            os.killpg(link.proc.pid, signal.SIGKILL)


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def test_overflow_while_the_telemetry_process_is_frozen_is_counted_exactly(make_link, anymal):
    # a 1 s poll: the packing thread falls behind and its queue (64, as the ring) overflows
    link = make_link(poll_period_s=1.0)
    link.start()
    gen = SyntheticTelemetry(anymal)
    assert link.proc is not None
    os.kill(link.proc.pid, signal.SIGSTOP)
    try:
        n = 300  # into 64 slots while nobody reads (and a hand-over queue as long)
        for k in range(n):
            link.publish(gen.snapshot(k))
        assert link.flush(timeout_s=20.0)
    finally:
        os.kill(link.proc.pid, signal.SIGCONT)
    stats = link.stop()
    assert link.exit_code == 0, link.stderr_tail()
    assert stats is not None and stats["thread_ended"]
    assert stats["enqueued"] == n and stats["invalid"] == 0
    assert stats["processed"] + stats["queue_dropped"] == n
    assert stats["queue_dropped"] >= n - 64 and stats["ring"]["state_lost"] >= n - 64
    assert stats["events_dropped"] == 0  # event batches have their own ring
    after = link.stats()  # the final counters and the loop side's stay readable
    assert after["processed"] == stats["processed"]
    # what the hand-over queue dropped never reached the writer, and is counted too
    h = after["handover"]
    assert h["put"] == n and h["packed"] == after["writer"]["written"] < n
    assert h["queued"] == 0 and h["extras_dropped"] == 0
    link.publish(gen.snapshot(n))  # a no-op once stopped, never an error
    assert stats["published"]["events"] == sum(1 for k in range(n) if gen.snapshot(k).events)


def test_the_telemetry_process_ends_when_the_robot_process_dies(tmp_path):
    # A robot process that starts its link and is then killed (SIGKILL: no clean-up at all).
    code = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from deploy.telemetry.link_process import LinkProcess
        from deploy.telemetry.publisher import PublisherConfig
        link = LinkProcess({ROBOT!r}, None, [{tcp_endpoint(free_tcp_port())!r}],
                           PublisherConfig(), None, log_dir=Path({str(tmp_path)!r}))
        link.start()
        print(link.proc.pid, flush=True)
        time.sleep(120)
    """)
    robot = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                             cwd=REPO, start_new_session=True)
    child = None
    try:
        line = robot.stdout.readline()  # bounded: the link's start timeout is 30 s
        assert line.strip().isdigit(), "robot process did not start its link"
        child = psutil.Process(int(line))
        os.killpg(robot.pid, signal.SIGKILL)
        robot.wait(timeout=10)
        child.wait(timeout=30)  # raises psutil.TimeoutExpired if it lingers
    finally:
        if robot.poll() is None:
            os.killpg(robot.pid, signal.SIGKILL)
            robot.wait(timeout=10)
        if child is not None and child.is_running():
            child.kill()
    assert "closed the control socket" in (tmp_path / "telemetry-link.err").read_text()


def test_a_dead_telemetry_process_never_stops_the_loop(make_link, anymal):
    link = make_link()
    link.start()
    assert link.proc is not None
    os.killpg(link.proc.pid, signal.SIGKILL)
    assert _wait(lambda: not link.running, 30.0)
    gen = SyntheticTelemetry(anymal)
    for k in range(10):
        link.publish(gen.snapshot(k))  # still just a hand-over
    assert link.flush(timeout_s=10.0)  # and the packing thread still writes the ring
    stats = link.stats()
    assert stats["writer"]["written"] == 10
    with pytest.raises(LinkProcessError, match="not running"):
        link.matching()
    link.stop()
    assert link.exit_code == -signal.SIGKILL


def test_a_taken_port_fails_start_with_the_childs_reason(make_link, tmp_path):
    port = free_tcp_port()
    with zenoh.open(load_config(listen=[tcp_endpoint(port)])):
        link = LinkProcess(ROBOT, None, [tcp_endpoint(port)], PublisherConfig(), None,
                           log_dir=tmp_path / "taken")
        with pytest.raises(LinkProcessError, match="is the port taken"):
            link.start()
        link.stop()
        assert link.exit_code == EXIT_RUNTIME_FAULT


def test_commands_are_forwarded_to_the_robot_process_handler(make_link):
    calls: list[tuple[str, dict, str]] = []

    def handler(command, args, operator):
        calls.append((command, args, operator))
        if command == "damping":
            raise RuntimeError("actuators not enabled")
        return command == "lower", f"{command} decided here"

    link = make_link(handler)
    link.start()
    endpoint = link.listen[0]
    with zenoh.open(load_config(mode="client", connect=[endpoint], listen=[])) as op:
        ok = send_command(op, ROBOT, "lower", "alice", {"speed": 0.5}, timeout_s=10.0)
        no = send_command(op, ROBOT, "rise", "alice", {}, timeout_s=10.0)
        err = send_command(op, ROBOT, "damping", "bob", {}, timeout_s=10.0)
    assert ok is not None and ok.accepted and ok.reason == "lower decided here"
    assert no is not None and not no.accepted and no.reason == "rise decided here"
    assert err is not None and not err.accepted and "actuators not enabled" in err.reason
    assert calls == [("lower", {"speed": 0.5}, "alice"), ("rise", {}, "alice"),
                     ("damping", {}, "bob")]
    stats = link.stop()
    assert stats is not None and stats["commands"] == {"served": 3, "refused": 2}
    assert link.commands_handled == 3


def test_a_frozen_telemetry_process_never_hangs_the_robot_side(make_link):
    link = make_link(request_timeout_s=0.5)
    link.start()
    assert link.proc is not None
    os.kill(link.proc.pid, signal.SIGSTOP)  # it stops reading its control socket
    sent = [link._chan.send({"op": "stats", "id": -1}) for _ in range(5000)]
    assert not all(sent)  # the socket filled up: sends fail instead of blocking
    with pytest.raises(LinkProcessError, match=r"not reading|did not answer"):
        link.request("stats")
    link.stop(timeout_s=2.0)  # stop -> close -> SIGTERM/SIGKILL of its group, bounded
    assert link.exit_code is not None and link.exit_code < 0


def test_the_final_drain_empties_the_ring_past_the_publisher_queue(tmp_path, anymal):
    link = LinkProcess(ROBOT, None, [tcp_endpoint(free_tcp_port())],
                       PublisherConfig(dims=_dims(anymal), queue_length=32), None,
                       log_dir=tmp_path / "drain", ring_sizes=RingSizes(state_slots=512))
    link.start()
    try:
        gen = SyntheticTelemetry(anymal)
        assert link.proc is not None
        os.kill(link.proc.pid, signal.SIGSTOP)
        try:
            for k in range(400):  # fits the ring, not the publisher's queue of 32
                link.publish(gen.snapshot(k))
        finally:
            os.kill(link.proc.pid, signal.SIGCONT)
        stats = link.stop()
    finally:
        link.stop()
    assert stats is not None and stats["enqueued"] == 400
    assert stats["processed"] + stats["queue_dropped"] == 400
    assert stats["ring"]["state_lost"] == 0
