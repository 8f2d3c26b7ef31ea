"""``python -m hal.sim``: the injected initial pose, exit codes, the waiting message, MuJoCo's log.

Real parts: the robot description, MuJoCo physics (SimBank), the controller's pinocchio model
(``wbc.model``, only here in the test, where the prong pose is computed as the runtime does).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hal.description import RobotDescription
from hal.errors import SimConfigError
from hal.sim.__main__ import bank_config_from, build_parser, parse_initial_pose
from hal.sim.bank import SimBank
from hal.transport import TransportConfig, close_buses, in_private_network_namespace, open_buses

REPO = Path(__file__).resolve().parents[2]


def _sim(*args: str, cwd: Path = REPO, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hal.sim", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _prong_pose(desc: RobotDescription) -> tuple[float, list[float]]:
    """Base height [m] and joints [rad] resting on the prongs, computed with wbc's model."""
    from wbc.model import build_model

    q = build_model(desc).q_on_prongs()
    return float(q[2]) + 0.002, [float(x) for x in q[7:]]


def test_prong_pose_injected_as_json_puts_the_prong_tips_on_the_floor(
        anymal: RobotDescription) -> None:
    height, joints = _prong_pose(anymal)
    text = json.dumps({"base_height_m": height, "q_joints_rad": joints})
    initial = parse_initial_pose(text, anymal)
    assert initial[0] == height and initial[1] == tuple(joints)
    args = build_parser().parse_args(["--initial-pose", text])
    buses = open_buses(anymal, TransportConfig("virtual", channel_prefix="pose-"))
    try:
        bank = SimBank(anymal, buses, bank_config_from({}, initial, anymal, mode=args.mode,
                                                       rate_hz=args.rate))
        q = bank.q_pin()
        assert q[2] == pytest.approx(height, abs=1e-9)
        assert np.allclose(q[7:], joints, atol=1e-9)
        for p in anymal.prongs:
            # tip sphere centre one radius (+ the 2 mm lift) above the floor
            z = float(bank.data.site_xpos[bank.index.prong_site_ids[p.name]][2])
            assert z == pytest.approx(p.tip_radius_m + 0.002, abs=1e-6)
    finally:
        close_buses(buses)


@pytest.mark.parametrize(("pose", "fragment"), [
    ("{not json", "--initial-pose: not valid JSON"),
    ("[0.3]", "--initial-pose: (top level): expected a table"),
    ('{"base_height_m": 0.3}', "--initial-pose: q_joints_rad: missing key"),
    ('{"base_height_m": 0.3, "q_joints_rad": [0, 0], "x": 1}', "--initial-pose: x: unknown key"),
    ('{"base_height_m": "high", "q_joints_rad": []}',
     "--initial-pose: base_height_m: expected a number in m"),
    ('{"base_height_m": -0.1, "q_joints_rad": []}', "base_height_m: must be > 0 m"),
    ('{"base_height_m": 0.3, "q_joints_rad": [0, 0]}',
     "q_joints_rad: expected 12 numbers in rad"),
])
def test_bad_initial_pose_names_the_key(anymal: RobotDescription, pose: str,
                                        fragment: str) -> None:
    with pytest.raises(SimConfigError) as info:
        parse_initial_pose(pose, anymal)
    assert fragment in str(info.value)


def test_initial_pose_outside_the_joint_limits_names_the_joint(anymal: RobotDescription) -> None:
    joints = [float(x) for x in anymal.q_stand_rad]
    joints[5] = 9.0
    with pytest.raises(SimConfigError, match=r"q_joints_rad\[5\]: LH_KFE = 9.0 rad is outside"):
        parse_initial_pose(json.dumps({"base_height_m": 0.5, "q_joints_rad": joints}), anymal)


def test_cli_bad_initial_pose_exits_2() -> None:
    out = _sim("--initial-pose", '{"base_height_m": 0.4, "q_joints_rad": [0.0]}')
    assert out.returncode == 2, out.stderr
    assert "configuration error: --initial-pose: q_joints_rad: expected 12 numbers" in out.stderr


def test_cli_start_option_is_gone() -> None:
    out = _sim("--start", "prongs")
    assert out.returncode == 2
    assert "unrecognized arguments: --start" in out.stderr


@pytest.mark.skipif(in_private_network_namespace(),
                    reason="inside a private network namespace udp_multicast is allowed")
def test_cli_udp_multicast_outside_a_namespace_exits_2_and_says_why() -> None:
    out = _sim("--interface", "udp_multicast")
    assert out.returncode == 2
    assert "needs a private network namespace" in out.stderr
    assert "ip netns exec" in out.stderr


def test_help_shows_the_defaults() -> None:
    text = build_parser().format_help()
    assert "(default: virtual)" in text and "(default: lockstep)" in text
    assert "(default: 400.0)" in text and "(default: anymal_b)" in text


def test_lockstep_bank_says_once_a_second_that_it_waits_for_commands(
        anymal: RobotDescription, caplog: pytest.LogCaptureFixture) -> None:
    buses = open_buses(anymal, TransportConfig("virtual", channel_prefix="wait-"))
    bank = SimBank(anymal, buses, bus_label="virtual channels wait-can0..wait-can4",
                   wait_hint="only a controller in this process can send on them")
    th = threading.Thread(target=bank.run, daemon=True)
    try:
        with caplog.at_level(logging.INFO, logger="hal.sim.bank"):
            th.start()
            time.sleep(2.5)
            bank.stop_event.set()
            th.join(10)
    finally:
        close_buses(buses)
    recs = [r for r in caplog.records if "waiting for COMMAND frames" in r.getMessage()]
    assert 2 <= len(recs) <= 3, [r.getMessage() for r in recs]  # at 0 s, 1 s (and 2 s)
    gaps = np.diff([r.created for r in recs])
    assert np.all(gaps > 0.95) and np.all(gaps < 1.5), gaps
    assert recs[0].getMessage() == (
        "waiting for COMMAND frames on virtual channels wait-can0..wait-can4 (lockstep: the "
        "physics advances when every actuator got its command); only a controller in this "
        "process can send on them")
    assert bank.t_s == 0.0  # nothing advanced without commands


_TRIGGER_WARNING = """
import sys
from pathlib import Path
import mujoco, numpy as np
from hal.description import load_description
from hal.sim.model import build_mujoco_model, direct_mujoco_log, mujoco_log_path
if len(sys.argv) > 1:
    direct_mujoco_log(Path(sys.argv[1]))
model, index = build_mujoco_model(load_description("anymal_b"))
data = mujoco.MjData(model)
data.qpos[:] = np.nan  # MuJoCo warns (bad qpos) and writes its log file
mujoco.mj_step(model, data)
print(mujoco_log_path())
"""


@pytest.mark.parametrize("run_folder", [False, True])
def test_mujoco_log_never_lands_in_the_current_directory(tmp_path: Path,
                                                         run_folder: bool) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run = tmp_path / "run"
    argv = [sys.executable, "-c", _TRIGGER_WARNING] + ([str(run)] if run_folder else [])
    tmp = tmp_path / "tmp"  # the default log folder is <tmp>/prong-mujoco-<uid>
    tmp.mkdir()
    out = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=120,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin",
                              "TMPDIR": str(tmp)})
    assert out.returncode == 0, out.stderr
    log_file = Path(out.stdout.strip().splitlines()[-1])
    assert not (cwd / "MUJOCO_LOG.TXT").exists()
    assert log_file.name == "MUJOCO_LOG.TXT" and log_file.is_absolute()
    expected = run if run_folder else tmp / f"prong-mujoco-{os.getuid()}"
    assert log_file.parent == expected.resolve()
    assert "Nan, Inf or huge value in QPOS" in log_file.read_text()
