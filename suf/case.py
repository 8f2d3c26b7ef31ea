"""Case files: one configuration, its contacts, end-effector, friction and torque limits (JSON).

Schema (every other key is an error naming it)::

    {
      "urdf": "anymal.urdf" | "anymal-kinova.urdf",   # example-robot-data, free-flyer root
      "q": [...],             # pinocchio configuration: base x,y,z [m], quaternion x,y,z,w,
                              # then joints [rad] in pinocchio's order
      "contacts": ["LF_FOOT", {"parent": "base", "position": [x, y, z],
                               "normal": [0, 0, 1], "name": "FRONT_PRONG",
                               "radius": 0.025}, ...],
      "end_effector": "j2s6s200_end_effector",
      "mu": 0.7,
      "tau_max": [...],       # optional, [N·m] per actuated joint (pinocchio order);
                              # absent: the URDF effort limits
      "v": [...], "a": [...]  # optional velocity and desired acceleration (nv each)
    }

Contact ``position`` is in the parent frame [m]; ``normal`` (world, unit, default +z) is the
surface normal of the contact; optional ``radius`` [m] (default 0) makes ``position`` the
centre of a sphere (a foot or a prong tip) whose contact is ``centre − radius·normal``
(see :class:`suf.problem.ContactPoint`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from suf.errors import SufInputError
from suf.models import load_model
from suf.problem import ContactPoint, ProblemBuilder, SufProblem

FloatArray = npt.NDArray[np.float64]

_KEYS = {"urdf", "q", "contacts", "end_effector", "mu", "tau_max", "v", "a"}
_REQUIRED = {"urdf", "q", "contacts", "end_effector", "mu"}
_CONTACT_KEYS = {"parent", "position", "normal", "name", "radius"}


@dataclass(frozen=True)
class Case:
    """A parsed, validated case (see the module docstring for units and frames)."""

    urdf: str
    q: FloatArray
    contacts: tuple[ContactPoint, ...]
    end_effector: str
    mu: float
    tau_max: FloatArray | None
    v: FloatArray | None
    a: FloatArray | None
    model: pin.Model

    def builder(self) -> ProblemBuilder:
        """A :class:`ProblemBuilder` for this case's model, contacts and limits."""
        return ProblemBuilder(self.model, self.contacts, self.end_effector, self.mu,
                              self.tau_max)

    def problem(self) -> SufProblem:
        """The RFP matrices at this case's configuration."""
        return self.builder().build(self.q, self.v, self.a)


def _vector(data: Mapping[str, Any], key: str, n: int, unit: str,
            where: str = "") -> FloatArray:
    v = data[key]
    key = f"{where}.{key}" if where else key
    if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, int | float)
                                      for x in v):
        raise SufInputError(f"{key}: expected a list of {n} numbers [{unit}]")
    if len(v) != n:
        raise SufInputError(f"{key}: expected {n} numbers [{unit}], got {len(v)}")
    arr = np.array(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise SufInputError(f"{key}: every value must be finite [{unit}]")
    return arr


def parse_case(data: Any) -> Case:
    """Validate parsed JSON; errors (:class:`SufInputError`) name the offending field."""
    if not isinstance(data, Mapping):
        raise SufInputError("case: expected a JSON object")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise SufInputError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(_KEYS))})")
    missing = sorted(_REQUIRED - set(data))
    if missing:
        raise SufInputError(f"{missing[0]}: missing key")
    urdf = data["urdf"]
    if not isinstance(urdf, str):
        raise SufInputError("urdf: expected a string")
    model = load_model(urdf)
    q = _vector(data, "q", model.nq, "m, quaternion x,y,z,w, rad")
    qn = float(np.linalg.norm(q[3:7]))
    if abs(qn - 1.0) > 1e-6:
        raise SufInputError(f"q: the base quaternion q[3:7] (x,y,z,w) must be unit, norm {qn:.6g}")
    contacts_raw = data["contacts"]
    if not isinstance(contacts_raw, list) or not contacts_raw:
        raise SufInputError("contacts: expected a non-empty list")
    contacts: list[ContactPoint] = []
    for i, c in enumerate(contacts_raw):
        where = f"contacts[{i}]"
        if isinstance(c, str):
            if not model.existFrame(c):
                raise SufInputError(f"{where}: unknown frame {c!r} in {urdf}")
            contacts.append(ContactPoint(parent=c, name=c))
            continue
        if not isinstance(c, Mapping):
            raise SufInputError(f"{where}: expected a frame name or an object")
        bad = sorted(set(c) - _CONTACT_KEYS)
        if bad:
            raise SufInputError(f"{where}.{bad[0]}: unknown key "
                                f"(allowed: {', '.join(sorted(_CONTACT_KEYS))})")
        for k in ("parent", "position"):
            if k not in c:
                raise SufInputError(f"{where}.{k}: missing key")
        parent = c["parent"]
        if not isinstance(parent, str) or not model.existFrame(parent):
            raise SufInputError(f"{where}.parent: unknown frame {parent!r} in {urdf}")
        pos = _vector(c, "position", 3, "m", where)
        normal = np.array([0.0, 0.0, 1.0])
        if "normal" in c:
            normal = _vector(c, "normal", 3, "-", where)
            nn = float(np.linalg.norm(normal))
            if not math.isclose(nn, 1.0, abs_tol=1e-6):
                raise SufInputError(f"{where}.normal: must be a unit vector, norm {nn:.6g}")
        name = c.get("name", f"{parent}+{pos.tolist()}")
        if not isinstance(name, str):
            raise SufInputError(f"{where}.name: expected a string")
        radius = c.get("radius", 0.0)
        if isinstance(radius, bool) or not isinstance(radius, int | float) or not (
                math.isfinite(radius) and radius >= 0):
            raise SufInputError(f"{where}.radius: expected a finite number >= 0 [m], "
                                f"got {radius!r}")
        contacts.append(ContactPoint(parent=parent, position_m=pos, normal=normal, name=name,
                                     radius_m=float(radius)))
    ee = data["end_effector"]
    if not isinstance(ee, str) or not model.existFrame(ee):
        raise SufInputError(f"end_effector: unknown frame {ee!r} in {urdf}")
    mu = data["mu"]
    if isinstance(mu, bool) or not isinstance(mu, int | float) or not (
            math.isfinite(mu) and mu > 0):
        raise SufInputError(f"mu: expected a finite number > 0, got {mu!r}")
    tau_max = None
    if "tau_max" in data:
        tau_max = _vector(data, "tau_max", model.nv - 6, "N·m")
        if np.any(tau_max <= 0):
            raise SufInputError("tau_max: every limit must be > 0 [N·m]")
    v = _vector(data, "v", model.nv, "m/s, rad/s") if "v" in data else None
    a = _vector(data, "a", model.nv, "m/s², rad/s²") if "a" in data else None
    return Case(urdf=urdf, q=q, contacts=tuple(contacts), end_effector=ee, mu=float(mu),
                tau_max=tau_max, v=v, a=a, model=model)


def load_case(path: str | Path) -> Case:
    """Read and validate a case file (JSON)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise SufInputError(f"case: cannot read {p}: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SufInputError(f"case: {p} is not valid JSON: {exc}") from exc
    return parse_case(data)
