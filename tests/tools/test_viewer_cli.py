"""The viewer's command line: the default endpoint, the help, --spawn without a display."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from deploy.telemetry.zenoh_config import (
    DEFAULT_ROBOT_ENDPOINT,
    ZENOH_DIR,
    endpoints,
    free_tcp_port,
    load_client_config,
    load_config,
    tcp_endpoint,
)
from hal.exit_codes import EXIT_NO_ANSWER, EXIT_USAGE
from tests.tools.help_checks import assert_help_shows_defaults
from tools.viewer.app import DISPLAY_VARIABLES, HEADLESS_SPAWN_RRD, build_parser, display_available

REPO = Path(__file__).resolve().parents[2]


def test_the_tools_connect_where_the_robot_listens_by_default():
    assert DEFAULT_ROBOT_ENDPOINT == "tcp/127.0.0.1:7447"
    assert endpoints(load_config(), "listen") == [DEFAULT_ROBOT_ENDPOINT]  # sim.json5
    client = load_client_config()  # the viewer's and the operator CLI's default
    assert endpoints(client, "connect") == [DEFAULT_ROBOT_ENDPOINT]
    assert endpoints(client, "listen") == []
    # a file that names its robot keeps it; --connect replaces both
    prod = load_client_config(ZENOH_DIR / "operator.json5", user="op", password="pw")
    assert endpoints(prod, "connect") == ["tls/robot.prong.local:7447"]
    other = tcp_endpoint(4711)
    assert endpoints(load_client_config(connect=[other]), "connect") == [other]
    assert build_parser().parse_args(["--rrd", "x.rrd"]).connect is None  # -> the default


def test_help_shows_every_default():
    assert_help_shows_defaults(build_parser())
    text = " ".join(build_parser().format_help().split())
    assert DEFAULT_ROBOT_ENDPOINT in text and str(HEADLESS_SPAWN_RRD) in text


def test_a_display_is_one_of_the_variables_set():
    assert not display_available({})
    assert not display_available({"DISPLAY": ""})
    assert display_available({"DISPLAY": ":0"})
    assert display_available({"WAYLAND_DISPLAY": "wayland-0"})


@pytest.mark.slow
def test_spawn_without_a_display_records_to_a_file_instead_of_hanging(tmp_path):
    endpoint = tcp_endpoint(free_tcp_port())
    env = {k: v for k, v in os.environ.items() if k not in DISPLAY_VARIABLES}
    # the venv's rerun viewer on PATH: without the display check the SDK would start it and
    # wait for its window
    env["PATH"] = os.pathsep.join((str(Path(sys.executable).parent), env.get("PATH", "")))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    with zenoh.open(load_config(listen=[endpoint])):  # the robot's side of the session
        t0 = time.monotonic()
        viewer = subprocess.Popen(
            [sys.executable, "-m", "tools.viewer", "--spawn", "--connect", endpoint,
             "--duration", "2", "--rerun-state-dir", str(tmp_path / "rerun")],
            cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            out, err = viewer.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(viewer.pid, signal.SIGKILL)
            out, err = viewer.communicate(timeout=30)
            pytest.fail(f"viewer --spawn without a display hung: {err[-3000:]}")
        finally:
            try:  # nothing it started may outlive it
                os.killpg(viewer.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            if viewer.poll() is None:
                viewer.wait(timeout=30)
        elapsed = time.monotonic() - t0
    rrd = tmp_path / HEADLESS_SPAWN_RRD
    assert viewer.returncode == 0, err[-3000:]
    assert "no display" in err and str(rrd) in err, err[-3000:]
    assert rrd.stat().st_size > 0
    assert json.loads(out.strip().splitlines()[-1])["rrd"] == str(HEADLESS_SPAWN_RRD)
    assert elapsed < 90.0


def _viewer(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tools.viewer", *args, "--rerun-state-dir",
                           str(tmp_path / "rerun")], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize(("args", "code", "says"), [
    (["--duration", "0"], EXIT_USAGE, "--duration 0.0: must be > 0"),
    (["--password-file", "/nonexistent/pw"], EXIT_USAGE, "--password-file"),
    (["--description", "no_such_robot"], EXIT_USAGE, "no_such_robot"),
    (["--connect", "NOPE"], EXIT_USAGE, "configuration"),
    (["--connect", "FREE_PORT", "--duration", "5"], EXIT_NO_ANSWER,
     "cannot open a Zenoh session"),
])
def test_expected_errors_exit_with_the_table_code_and_one_line(tmp_path, args, code, says):
    args = [tcp_endpoint(free_tcp_port()) if a == "FREE_PORT" else a for a in args]
    out = _viewer(["--rrd", str(tmp_path / "v.rrd"), *args], tmp_path)
    assert out.returncode == code, out.stderr[-2000:]
    assert says in out.stderr and "Traceback" not in out.stderr, out.stderr[-2000:]
