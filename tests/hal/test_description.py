"""The robot description loader: the shipped files load, bad files fail naming key and unit."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from hal.description import ROBOTS_DIR, load_description, parse_description
from hal.errors import DescriptionError


@pytest.mark.parametrize("name", ["anymal_b", "anymal_b_kinova"])
def test_shipped_descriptions_match_pinocchio(name: str) -> None:
    desc = load_description(name)
    model = pin.buildModelFromUrdf(str(desc.urdf_path), pin.JointModelFreeFlyer())
    assert [model.names[i] for i in range(2, model.njoints)] == list(desc.joint_names)
    assert desc.q_stand_pinocchio.shape == (model.nq,)
    assert desc.tau_max_Nm.shape == (model.nv - 6,)
    assert [a.joint for a in desc.can.actuators] == list(desc.joint_names)
    assert desc.can.imu_bus == "can4"
    assert len(desc.prongs) == 2
    assert np.all(desc.tau_max_Nm > 0)


def test_leg_buses_have_three_actuators(anymal) -> None:
    legs = [b for b in anymal.can.buses if b.actuators]
    assert [b.name for b in legs] == ["can0", "can1", "can2", "can3"]
    assert all(len(b.actuators) == 3 for b in legs)
    assert {b.actuators[0].joint[:2] for b in legs} == {"LF", "RF", "LH", "RH"}


def test_arrays_are_read_only(anymal) -> None:
    with pytest.raises(ValueError):
        anymal.tau_max_Nm[0] = 1.0


def _data() -> dict[str, Any]:
    return tomllib.loads((ROBOTS_DIR / "anymal_b.toml").read_text())


def _fails(data: dict[str, Any], *fragments: str) -> None:
    with pytest.raises(DescriptionError) as info:
        parse_description(data, Path("bad.toml"))
    msg = str(info.value)
    for f in fragments:
        assert f in msg, msg


def test_unknown_top_key() -> None:
    d = _data()
    d["robtos"] = {}
    _fails(d, "robtos", "unknown key")


def test_negative_torque_limit_names_key_and_unit() -> None:
    d = _data()
    d["limits"]["KFE"]["tau_max_Nm"] = -3.0
    _fails(d, "limits.KFE.tau_max_Nm", "N·m")


def test_torque_limit_above_urdf_effort() -> None:
    d = _data()
    d["limits"]["HFE"]["tau_max_Nm"] = 500.0
    _fails(d, "limits.HFE.tau_max_Nm", "URDF effort")


def test_wrong_type_names_unit() -> None:
    d = _data()
    d["prongs"][0]["tip_radius_m"] = "big"
    _fails(d, "prongs[0].tip_radius_m", "m")


def test_prong_vector_length() -> None:
    d = _data()
    d["prongs"][1]["tip_position_m"] = [0.1, 0.0]
    _fails(d, "prongs[1].tip_position_m", "3 numbers")


def test_joint_order_must_be_pinocchios() -> None:
    d = _data()
    order = d["joints"]["order"]
    order[3], order[6] = order[6], order[3]
    _fails(d, "joints.order", "pinocchio")


def test_missing_joint_in_order() -> None:
    d = _data()
    d["joints"]["order"] = d["joints"]["order"][:-1]
    _fails(d, "joints.order", "RH_KFE")


def test_unknown_joint_in_can_mapping() -> None:
    d = _data()
    d["can"]["buses"][0]["actuators"][0]["joint"] = "LF_XYZ"
    _fails(d, "can.buses[0].actuators[0].joint", "LF_XYZ")


def test_duplicate_node_id() -> None:
    d = _data()
    d["can"]["buses"][1]["actuators"][1]["node_id"] = 1
    _fails(d, "can.buses[1].actuators[1].node_id", "used twice")


def test_stand_pose_outside_limits() -> None:
    d = _data()
    d["stand"]["q_rad"]["LF_HAA"] = 2.0
    _fails(d, "stand.q_rad.LF_HAA", "limits")


def test_unknown_frame() -> None:
    d = _data()
    d["robot"]["feet"] = ["LF_FOOT", "LF_TOE"]
    _fails(d, "robot.feet", "LF_TOE")


def test_bad_toml_file(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("[robot\nname=1")
    with pytest.raises(DescriptionError, match="not valid TOML"):
        load_description(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DescriptionError, match="cannot read"):
        load_description(tmp_path / "nope.toml")
