"""RobotLink end to end: session, publisher, command server and viewer child writing an .rrd."""

from __future__ import annotations

import math

import numpy as np
import psutil
import pytest
import zenoh

from deploy.telemetry.robot_link import (
    RobotLink,
    RobotLinkError,
    can_counters_from,
    snapshot_from_loop,
    stage_times_from,
)
from deploy.telemetry.schema import SafetyEvent
from deploy.telemetry.zenoh_config import free_tcp_port, load_config, tcp_endpoint
from tools.operator.client import send_command
from tools.synthetic_telemetry import SyntheticTelemetry

ROBOT = "anymal_b"


def _read_rrd(path):
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        cols = {n: rb.column(n).to_pylist() for n in names}
        for i in range(chunk.num_rows):
            rows.setdefault(chunk.entity_path, []).append({n: cols[n][i] for n in names})
    return rows


def _rebuilt(gen: SyntheticTelemetry, k: int):
    """The synthetic snapshot of tick k, rebuilt through snapshot_from_loop (the real path)."""
    s = gen.snapshot(k)
    return snapshot_from_loop(
        tick=s.tick, time_s=s.time_s, phase=s.phase, q=s.q, v=s.v, tau_cmd_Nm=s.tau_cmd_Nm,
        tau_meas_Nm=s.tau_meas_Nm, temperature_C=s.temperature_C,
        contact_forces_N=s.contact_forces_N, task_errors=s.task_errors,
        stage_times_s=s.stage_times_s, deadline_misses=s.deadline_misses,
        can_counters=s.can_counters, bus_load=s.bus_load, suf_N=s.suf_N,
        suf_age_s=s.suf_age_s, suf_direction=s.suf_direction,
        suf_thresholds_N=s.suf_thresholds_N,
        rfp=(s.rfp.vertices_N, s.rfp.faces, s.rfp.revision) if s.rfp else None,
        events=[(e.severity, e.text, e.source) for e in s.events])


@pytest.mark.slow
def test_robot_link_records_what_was_published(tmp_path, anymal):
    endpoint = tcp_endpoint(free_tcp_port())
    rrd = tmp_path / "link.rrd"
    commands: list[tuple[str, str]] = []

    def handler(command, args, operator):
        commands.append((command, operator))
        return command != "rise", "ok" if command != "rise" else "not on prongs"

    gen = SyntheticTelemetry(anymal)
    link = RobotLink(ROBOT, None, [endpoint], handler, rrd, description=anymal,
                     viewer_log_dir=tmp_path / "viewer")
    try:
        link.start()
        viewer_pid = link.stats()["viewer"]["pid"]
        with zenoh.open(load_config(mode="client", connect=[endpoint], listen=[])) as op:
            reply = send_command(op, ROBOT, "lower", "alice", {}, timeout_s=5.0)
            refused = send_command(op, ROBOT, "rise", "alice", {}, timeout_s=5.0)
        n = 400
        for k in range(n):
            link.publish(_rebuilt(gen, k))
        stats = link.stop()
    finally:
        link.stop()
    assert link.stop() == stats  # idempotent
    assert not psutil.pid_exists(viewer_pid) or psutil.Process(viewer_pid).status() == "zombie"
    assert reply is not None and reply.accepted and reply.reason == "ok"
    assert refused is not None and not refused.accepted and refused.reason == "not on prongs"
    assert commands == [("lower", "alice"), ("rise", "alice")]
    assert stats["commands"] == {"served": 2, "refused": 1}

    pub = stats["publisher"]
    assert pub["enqueued"] == n and pub["invalid"] == 0, pub["last_invalid"]
    assert pub["processed"] + pub["queue_dropped"] == n
    viewer = stats["viewer"]
    assert viewer["exit_code"] == 0 and not viewer["killed"]
    summary = viewer["summary"]
    assert summary["final_received"] is True
    for topic, count in summary["topics"].items():
        assert count["received"] + count["missed"] == pub["published"][topic], topic

    rows = _read_rrd(rrd)
    tau = [r for r in rows["/joints/tau_cmd"] if r.get("Scalars:scalars") is not None]
    received = summary["topics"]["state"]["received"]
    assert len(tau) == received == summary["logged"]["state"]
    ticks = [r["tick"] for r in tau]
    assert ticks == sorted(set(ticks))
    assert n - len(ticks) == pub["queue_dropped"] + summary["topics"]["state"]["missed"]
    for r in tau[:: max(1, len(tau) // 20)]:
        assert np.allclose(r["Scalars:scalars"], gen.snapshot(r["tick"]).tau_cmd_Nm, atol=1e-12)
    temps = [r for r in rows["/thermal/temperature"] if r.get("Scalars:scalars") is not None]
    assert len(temps) == summary["topics"]["thermal"]["received"] == pub["published"]["thermal"]
    meshes = [r for r in rows["/rfp/mesh"] if r.get("Mesh3D:vertex_positions") is not None]
    assert len(meshes) == pub["published"]["rfp"] >= 1


def test_publish_before_start_and_after_stop_is_counted_not_raised(anymal):
    link = RobotLink(ROBOT, None, [tcp_endpoint(free_tcp_port())], description=anymal)
    snap = SyntheticTelemetry(anymal).snapshot(0)
    link.publish(snap)
    link.start()
    link.publish(snap)
    stats = link.stop()
    link.publish(snap)
    assert stats["publisher"]["enqueued"] == 1 and stats["publisher"]["processed"] == 1
    assert link.stats()["published_while_not_running"] == 2
    assert "viewer" not in stats and "commands" not in stats


def test_viewer_that_cannot_subscribe_fails_start_clearly(tmp_path, anymal):
    # The viewer is told a robot name the description loader does not know: it exits.
    link = RobotLink(ROBOT, None, [tcp_endpoint(free_tcp_port())], None, tmp_path / "x.rrd",
                     description=anymal, description_name="no_such_robot",
                     viewer_start_timeout_s=60.0)
    with pytest.raises(RobotLinkError, match="viewer exited with code"):
        link.start()
    assert link.stats()["stopped"] and not link.stats()["viewer"]["running"]


def test_listen_endpoint_without_fixed_port_is_refused(tmp_path, anymal):
    link = RobotLink(ROBOT, None, ["tcp/127.0.0.1:0"], None, tmp_path / "x.rrd",
                     description=anymal)
    with pytest.raises(RobotLinkError, match="no fixed port"):
        link.start()


def test_snapshot_from_loop_copies_checks_and_maps(anymal):
    n = anymal.n_joints
    q = np.zeros(7 + n)
    q[6] = 1.0
    forces = {"LF_FOOT": [0.0, 0.0, 80.0], "FRONT_PRONG": np.array([1.0, 0.0, 2.0])}
    s = snapshot_from_loop(tick=3, time_s=0.0075, phase="STAND", q=q, v=np.zeros(6 + n),
                           tau_cmd_Nm=np.ones(n), tau_meas_Nm=np.ones(n),
                           temperature_C=np.full(n, 30.0), contact_forces_N=forces,
                           can_counters={"tx_frames": 10, "lost": np.array([1, 2]),
                                         "bus_recoveries": {"can0": 1}},
                           events=[("warning", "hot", "safety"), SafetyEvent("info", "x")])
    s.check(7 + n, 6 + n, n)
    q[0] = 5.0
    assert s.q[0] == 0.0  # a copy
    assert s.contact_state == {"LF_FOOT": True, "FRONT_PRONG": False}
    assert s.can_counters == {"tx_frames": 10, "lost": 3, "bus_recoveries/can0": 1}
    assert math.isnan(s.suf_N) and s.events[0] == SafetyEvent("warning", "hot", "safety")
    with pytest.raises(ValueError, match="tau_meas_Nm"):
        snapshot_from_loop(tick=0, time_s=0.0, phase="STAND", q=q, v=np.zeros(6 + n),
                           tau_cmd_Nm=np.ones(n), tau_meas_Nm=np.ones(n - 1),
                           temperature_C=np.ones(n))
    with pytest.raises(ValueError, match="severity"):
        snapshot_from_loop(tick=0, time_s=0.0, phase="STAND", q=q, v=np.zeros(6 + n),
                           tau_cmd_Nm=np.ones(n), tau_meas_Nm=np.ones(n),
                           temperature_C=np.ones(n), events=[("loud", "x")])
    assert can_counters_from({"a": 1.0, "b": float("inf")}) == {"a": 1}
    flat = can_counters_from({"tx": 2, "bus_recoveries": {"can0": 1}})
    assert can_counters_from(flat) is flat  # flattened once, passed through after
    assert can_counters_from(dict(flat)) == flat and can_counters_from(dict(flat)) is not flat


def test_stage_times_from_a_wbc_stage_timer():
    from wbc.loop import StageTimer

    t = StageTimer(capacity=4)
    t.record("control", 0.001)
    t.end_tick()
    times = stage_times_from(t)
    assert times["control"] == 0.001 and set(times) == set(t.stages)
