"""pinocchio models and contact sets for the scenarios (example-robot-data URDFs).

Until :mod:`wbc.model` provides the model built from the robot description, the models are
loaded here directly from example-robot-data with a free-flyer root; the prongs come from
``hal.description.load_description("anymal_b")`` (contact point = tip centre minus the tip
radius along base −z, in the base frame), so every number exists once.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import pinocchio as pin

from hal.description import example_robot_data_dir, load_description
from suf.errors import SufInputError
from suf.problem import ContactPoint

#: URDF file names accepted in case files, relative to example-robot-data's ANYmal B folder.
URDFS = {
    "anymal.urdf": "anymal_b_simple_description/robots/anymal.urdf",
    "anymal-kinova.urdf": "anymal_b_simple_description/robots/anymal-kinova.urdf",
}
FEET = ("LF_FOOT", "LH_FOOT", "RF_FOOT", "RH_FOOT")
ARM_END_EFFECTOR = "j2s6s200_end_effector"


@lru_cache(maxsize=4)
def load_model(urdf: str) -> pin.Model:
    """Free-flyer pinocchio model of ``"anymal.urdf"`` or ``"anymal-kinova.urdf"``.

    The returned model is shared: copy it before modifying it.
    """
    if urdf not in URDFS:
        raise SufInputError(f"urdf: expected one of {sorted(URDFS)}, got {urdf!r}")
    path = example_robot_data_dir() / URDFS[urdf]
    return pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())


def prong_contacts(description: str = "anymal_b") -> tuple[ContactPoint, ...]:
    """The prong tips as contacts fixed in the base frame (level ground normal)."""
    desc = load_description(description)
    return tuple(
        ContactPoint(parent=desc.base_link, position_m=np.array(p.contact_point_m, dtype=float),
                     name=p.name)
        for p in desc.prongs
    )


def foot_contacts(feet: tuple[str, ...] = FEET) -> tuple[ContactPoint, ...]:
    """Foot frames as point contacts on level ground (the FOOT frames are at the sole)."""
    return tuple(ContactPoint(parent=f, name=f) for f in feet)


def wbc_contacts(robot: Any, names: Sequence[str],
                 sphere: bool = True) -> tuple[ContactPoint, ...]:
    """Contacts on level ground from :mod:`wbc.model`'s frames (foot and prong sphere centres).

    Args:
        robot: a ``wbc.model.RobotModel`` (from ``build_model(load_description(...))``).
        names: feet (``"LF_FOOT"``) and prongs (``"FRONT_PRONG"``), from
            ``robot.contact_names``.
        sphere: True (the SUF's convention): the contact is where each sphere touches the
            ground, ``centre − radius·e_z``, a point of the shank or base at the current
            configuration. False: a point contact at the sphere centre (the WBC's convention,
            which moves the line of action of friction forces up by one radius).

    Use with ``ProblemBuilder(robot.model, wbc_contacts(robot, names), ee, mu,
    robot.tau_max_Nm)``; :class:`suf.monitor.SufMonitor` does exactly that.
    """
    fids = robot.contact_frame_ids(names)
    return tuple(
        ContactPoint(parent=robot.model.frames[f].name, name=n,
                     radius_m=float(robot.contact_radius_m(n)) if sphere else 0.0)
        for f, n in zip(fids, names, strict=True))
