"""Viewer process end to end: Zenoh -> Rerun .rrd, read back and compared with what was sent."""

from __future__ import annotations

import ipaddress
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import zenoh

from deploy.telemetry.publisher import PublisherConfig, TelemetryPublisher
from deploy.telemetry.schema import topic_key
from deploy.telemetry.zenoh_config import (
    free_tcp_port,
    load_config,
    subscriber_matches,
    tcp_endpoint,
)
from tools.synthetic_telemetry import SyntheticTelemetry

ROBOT = "anymal_b"
REPO = Path(__file__).resolve().parents[2]


def wait_for_subscriber(session: zenoh.Session, robot: str, timeout_s: float) -> bool:
    """Wait until a subscriber matches ``prong/<robot>/telemetry/state`` (or the timeout [s])."""
    probe = session.declare_publisher(topic_key(robot, "state"))
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if subscriber_matches(probe):
                return True
            time.sleep(0.02)
        return False
    finally:
        probe.undeclare()


def _non_loopback(proc: psutil.Process) -> list[str]:
    bad = []
    for p in [proc, *proc.children(recursive=True)]:
        try:
            conns = p.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        for c in conns:
            for addr in (c.laddr, c.raddr):
                if addr and not ipaddress.ip_address(addr.ip).is_loopback:
                    bad.append(f"pid {p.pid}: {c}")
    return bad


def _read_rrd(path: Path) -> dict[str, list[dict]]:
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        cols = {n: rb.column(n).to_pylist() for n in names}
        for i in range(chunk.num_rows):
            rows.setdefault(chunk.entity_path, []).append({n: cols[n][i] for n in names})
    return rows


@pytest.mark.slow
def test_viewer_records_what_was_published_and_stays_on_loopback(tmp_path, anymal):
    endpoint = tcp_endpoint(free_tcp_port())
    rrd = tmp_path / "trial.rrd"
    gen = SyntheticTelemetry(anymal)
    with zenoh.open(load_config(listen=[endpoint])) as session:
        viewer = subprocess.Popen(
            [sys.executable, "-m", "tools.viewer", "--connect", endpoint, "--rrd", str(rrd),
             "--until-final", "--idle-timeout", "60", "--rerun-state-dir",
             str(tmp_path / "rerun")], cwd=REPO, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        bad: list[str] = []
        stop = threading.Event()

        def watch() -> None:
            proc = psutil.Process(viewer.pid)
            while not stop.is_set() and viewer.poll() is None:
                bad.extend(_non_loopback(proc))
                time.sleep(0.05)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            assert wait_for_subscriber(session, ROBOT, 60.0), "viewer never subscribed"
            pub = TelemetryPublisher(session, ROBOT, PublisherConfig(dims=(19, 18, 12)))
            pub.start()
            n = 1200  # 3 s of a 400 Hz loop, published as fast as the thread goes
            for k in range(n):
                pub.enqueue(gen.snapshot(k), copy=False)
                if k % 40 == 0:
                    time.sleep(0.1)  # 4x faster than real time
            assert pub.stop(timeout_s=10.0)
            st = pub.stats()
            out, err = viewer.communicate(timeout=120)
        finally:
            stop.set()
            if viewer.poll() is None:
                viewer.kill()
                viewer.wait(timeout=10)
            watcher.join(5)
    assert viewer.returncode == 0, err[-3000:]
    assert bad == [], bad
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final_received"]
    topics = summary["topics"]
    for topic, count in topics.items():
        assert count["received"] + count["missed"] == st.published[topic], topic
    assert st.queue_dropped + st.processed == n

    rows = _read_rrd(rrd)
    tau = [r for r in rows["/joints/tau_cmd"] if r.get("Scalars:scalars") is not None]
    assert len(tau) == topics["state"]["received"] == summary["logged"]["state"]
    ticks = [r["tick"] for r in tau]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    # No gap beyond what was counted: every snapshot is either in the file or counted.
    assert (n - len(ticks)) == st.queue_dropped + topics["state"]["missed"]
    for r in tau[:: max(1, len(tau) // 25)]:
        expected = gen.snapshot(r["tick"]).tau_cmd_Nm
        assert np.allclose(r["Scalars:scalars"], expected, rtol=0, atol=1e-12), r["tick"]
        assert r["controller_time"].total_seconds() == pytest.approx(r["tick"] / 400.0,
                                                                     abs=1e-6)
    temps = [r for r in rows["/thermal/temperature"] if r.get("Scalars:scalars") is not None]
    assert len(temps) == topics["thermal"]["received"]
    events = [t for r in rows["/log/events"] for t in r.get("TextLog:text") or []]
    assert "[wbc.phases] phase -> LOWER_TO_PRONGS" in events
    meshes = [r for r in rows["/rfp/mesh"] if r.get("Mesh3D:vertex_positions") is not None]
    assert len(meshes) == topics["rfp"]["received"]
    assert "/world/robot/LF_KFE" in rows and "/world/contacts/forces" in rows
    analytics = json.loads((tmp_path / "rerun" / "config" / "rerun" / "analytics.json")
                           .read_text())
    assert analytics["analytics_enabled"] is False
