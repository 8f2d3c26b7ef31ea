"""Acceptance (hal): a run's frames logged in candump format replay and decode with cantools."""

from __future__ import annotations

from pathlib import Path

import can
import cantools

from hal import codec
from hal.driver import ActuatorDriver
from hal.sim.bank import BankConfig
from tests.integration.helpers import sim_bank_thread
from wbc.joint_pd import JointPdStand
from wbc.model import build_model


def test_candump_log_replays_and_decodes_with_cantools(anymal, tmp_path: Path) -> None:
    rm = build_model(anymal)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    log_path = tmp_path / "run.log"
    with sim_bank_thread(anymal, BankConfig()) as sim:
        drv = ActuatorDriver(anymal, sim.driver_buses, frame_logger=can.Logger(str(log_path)))
        drv.receive(timeout_s=1.0)
        drv.enable(timeout_s=2.0)
        last_state = None
        for _ in range(200):
            last_state, _imu = drv.receive(timeout_s=1.0)
            drv.send(ctrl.command(last_state))
        sent_q_ref = ctrl.command(last_state).q_ref
        drv.close()  # flushes the log
    db = cantools.database.load_file(str(codec.DBC_PATH))
    kinds: dict[str, int] = {}
    cmd_q: dict[tuple[str, int], float] = {}
    state_q: dict[tuple[str, int], float] = {}
    for msg in can.LogReader(str(log_path)):
        decoded = db.decode_message(msg.arbitration_id, bytes(msg.data))
        name = db.get_message_by_frame_id(msg.arbitration_id).name
        kind = name.rsplit("_", 1)[0] if name[-2:].isdigit() else name
        kinds[kind] = kinds.get(kind, 0) + 1
        kind_enum, node = codec.classify(msg.arbitration_id)
        if kind_enum is codec.FrameKind.COMMAND:
            cmd_q[(str(msg.channel), node)] = float(decoded["q_ref"])
        elif kind_enum is codec.FrameKind.STATE:
            state_q[(str(msg.channel), node)] = float(decoded["q"])
    assert kinds["COMMAND"] == 200 * anymal.n_joints
    assert kinds["STATE"] >= 200 * anymal.n_joints
    assert kinds["CONTROL"] == anymal.n_joints and kinds["HEARTBEAT"] >= anymal.n_joints
    assert kinds["IMU_QUAT"] > 0
    # the log carries the bus of each frame: the last command per actuator is the controller's
    for a in anymal.can.actuators:
        assert abs(cmd_q[(a.bus, a.node_id)] - sent_q_ref[a.joint_index]) <= 1e-4 + 1e-12
        assert abs(state_q[(a.bus, a.node_id)] - last_state.q[a.joint_index]) < 0.01
