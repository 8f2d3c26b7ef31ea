"""Stack tasks and contacts into the five priority levels of the paper's controller (Sec. VI).

1. dynamic feasibility: floating-base EoM rows and contact acceleration constraints
   (equalities, feet and prongs in one augmented contact Jacobian); friction pyramids,
   unilateral / bounded normal forces and torque bounds (inequalities);
2. torso angular acceleration; 3. torso linear acceleration (no freedom left when both prongs
   touch); 4. swing-foot accelerations; 5. torque minimisation + contact-force regularisation.

A phase is data: a list of :class:`~wbc.tasks.Contact` and the tasks of levels 2–5. The
hierarchy is solved by :class:`wbc.hqp.HqpSolver` (build here, solve there, as pink does).

Typical tick::

    terms = compute_terms(model, data, q, v)
    layout = VariableLayout(model.nv, len(contacts))
    tasks = [[base_angular_acceleration_task(...)], [base_linear_acceleration_task(...)],
             [swing_foot_task(...) for each swing foot], []]
    problem = builder.build(data, q, v, contacts, tasks, terms)
    solution = solver.solve(problem)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from wbc.errors import NonFiniteInput
from wbc.tasks import (
    Contact,
    DynamicsTerms,
    Task,
    VariableLayout,
    contact_force_regularisation_task,
    even_normal_force_reference,
    friction_block,
    torque_map,
)

FloatArray = npt.NDArray[np.float64]

LEVEL_NAMES = (
    "dynamic_feasibility",
    "torso_angular",
    "torso_linear",
    "swing_feet",
    "torque_min",
)
"""Names of the five levels, highest priority first."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class Level:
    """One priority level: minimise ``‖w ∘ (A x − b)‖²`` subject to ``lb ≤ C x ≤ ub``.

    At level 0 (dynamic feasibility) both are hard: ``A x = b`` (in the least-squares sense if
    inconsistent) and ``lb ≤ C x ≤ ub``. At lower levels the inequalities are soft (slack
    variables, fixed once the level is solved) and every level-0 inequality stays hard.

    Attributes:
        name: Level name.
        A, b, w: Stacked equality rows of the level's tasks, with per-row weights.
        C, lb, ub: Stacked inequality rows (±inf allowed).
        task_names: Names of the tasks, in row order.
        eq_rows, in_rows: Row range of each task in A and in C (``(start, stop)`` pairs).
    """

    name: str
    A: FloatArray
    b: FloatArray
    w: FloatArray
    C: FloatArray
    lb: FloatArray
    ub: FloatArray
    task_names: tuple[str, ...] = ()
    eq_rows: tuple[tuple[int, int], ...] = ()
    in_rows: tuple[tuple[int, int], ...] = ()

    @property
    def n_eq(self) -> int:
        """Number of equality rows."""
        return int(self.A.shape[0])

    @property
    def n_in(self) -> int:
        """Number of inequality rows."""
        return int(self.C.shape[0])

    @classmethod
    def from_tasks(cls, name: str, tasks: Sequence[Task], n: int) -> Level:
        """Stack tasks (in order) into one level of an n-variable problem."""
        for t in tasks:
            if t.A.shape[1] != n:
                raise ValueError(
                    f"level {name!r}: task {t.name!r} has {t.A.shape[1]} columns, "
                    f"the decision vector has {n}"
                )
        eq_rows: list[tuple[int, int]] = []
        in_rows: list[tuple[int, int]] = []
        me = mi = 0
        for t in tasks:
            eq_rows.append((me, me + t.n_eq))
            in_rows.append((mi, mi + t.n_in))
            me += t.n_eq
            mi += t.n_in
        if len(tasks) == 1:
            t = tasks[0]
            A, b, w, C, lo, up = t.A, t.b, t.weight, t.C, t.lb, t.ub
        elif tasks:
            A = np.concatenate([t.A for t in tasks])
            b = np.concatenate([t.b for t in tasks])
            w = np.concatenate([t.weight for t in tasks])
            C = np.concatenate([t.C for t in tasks])
            lo = np.concatenate([t.lb for t in tasks])
            up = np.concatenate([t.ub for t in tasks])
        else:
            A, C = np.zeros((0, n)), np.zeros((0, n))
            b = w = lo = up = np.zeros(0)
        return cls(name, A, b, w, C, lo, up, tuple(t.name for t in tasks), tuple(eq_rows),
                   tuple(in_rows))


@dataclass(frozen=True)
class WbcProblem:
    """The hierarchy of one tick, ready for :meth:`wbc.hqp.HqpSolver.solve`.

    Attributes:
        levels: The five levels (index 0 = dynamic feasibility).
        layout: Layout of x = (q̈, λ).
        contacts: Active contacts, in the order of λ.
        torque_map: T (na × n): joint torques ``τ = T x + t0`` [N·m].
        torque_offset: t0 (na,) [N·m].
        q, v: The state the problem was built at (pinocchio convention).
        stacked: Optional :class:`StackedRows` whose row blocks are the levels' A, b, w
            (the levels' arrays are views into it), so a solver can evaluate every level's
            residual with one product.
    """

    levels: tuple[Level, ...]
    layout: VariableLayout
    contacts: tuple[Contact, ...]
    torque_map: FloatArray
    torque_offset: FloatArray
    q: FloatArray
    v: FloatArray
    stacked: StackedRows | None = None


@dataclass(frozen=True)
class StackedRows:
    """Every level's equality rows in one array: level i is rows ``starts[i]:starts[i + 1]``.

    Attributes:
        A: (m × n) stacked equality matrices.
        b: (m,) stacked targets.
        w: (m,) stacked row weights.
        starts: Row offset of each level, plus the total (len = levels + 1).
    """

    A: FloatArray
    b: FloatArray
    w: FloatArray
    starts: tuple[int, ...]


@dataclass(frozen=True)
class MotionRows:
    """One task for :meth:`LevelBuilder.build_rows`: rows ``J q̈ = rhs`` (or ``J x = rhs``).

    Attributes:
        name: Task name.
        J: (m × nv) task Jacobian (world frame rows), or (m × (nv + 3k)) rows on the whole
            decision vector x = (q̈, λ) (a task on the contact forces).
        rhs: (m,) desired task acceleration minus the drift ``J̇ q̇`` [m/s², rad/s²].
        weight: Row weight within the level.
    """

    name: str
    J: FloatArray
    rhs: FloatArray
    weight: float = 1.0


@dataclass(frozen=True)
class _Template:
    """What is constant for one contact set and one layout of motion rows."""

    A: FloatArray
    w: FloatArray
    C: FloatArray
    lb: FloatArray
    ub: FloatArray
    starts: tuple[int, ...]
    motion_rows: tuple[tuple[tuple[int, int], ...], ...]
    task_names: tuple[tuple[str, ...], ...]
    eq_rows: tuple[tuple[tuple[int, int], ...], ...]
    empty_C: FloatArray
    empty_rows: FloatArray


@dataclass(frozen=True)
class Regularisation:
    """Level-5 weights.

    Attributes:
        torque_weight: Row weight of each joint torque [1/(N·m)] (scalar or per joint).
        force_weight: Row weight of the contact-force regularisation [1/N] (needed against
            internal forces). Standing on 4 feet with torque_weight 1: 0 →
            ±19.8 N sideways internal forces (max |τ| 8.2 N·m), 0.1 → ±19.1 N, 1.0 → ±4.2 N
            (12.4 N·m), 3.0 → ±0.6 N (13.3 N·m).
        force_ref_N: Reference contact forces (3k,) world [N]; None shares the robot's weight
            evenly along the contact normals (respecting each contact's fz_max_N).
    """

    torque_weight: FloatArray | float = 1.0
    force_weight: FloatArray | float = 1.0
    force_ref_N: FloatArray | None = None


def _check_state_and_levels(q: FloatArray, v: FloatArray, what: str, lists: Sequence[object],
                            names: Sequence[str], first_level: int) -> None:
    """Check that q and v are finite and that ``lists`` has one entry per level of ``names``.

    ``first_level`` is the 1-based number of the first of those levels (for the message); a
    wrong count raises a ValueError naming the argument ``what`` and the levels.
    """
    _check_finite("q", q)
    _check_finite("v", v)
    n = len(names)
    if len(lists) != n:
        raise ValueError(
            f"{what} must hold {n} lists (levels {first_level}–{first_level + n - 1}: "
            f"{', '.join(names)}), got {len(lists)}"
        )


def _check_finite(name: str, arr: FloatArray) -> None:
    if not math.isfinite(float(np.sum(arr))):
        bad = np.flatnonzero(~np.isfinite(np.asarray(arr, float)))
        if bad.size:
            raise NonFiniteInput(name, f"entries {bad[:6].tolist()}")


class LevelBuilder:
    """Builds :class:`WbcProblem` s for one robot model; caches what is constant per contact set.

    Args:
        model: pinocchio model (free-flyer root).
        tau_max_Nm: Torque bound per actuated joint (nv − 6,) [N·m].
        mu: Default friction coefficient (contacts may override).
        regularisation: Level-5 weights.
    """

    def __init__(
        self,
        model: pin.Model,
        tau_max_Nm: FloatArray,
        mu: float,
        regularisation: Regularisation | None = None,
    ) -> None:
        tau_max = np.asarray(tau_max_Nm, dtype=float).reshape(-1)
        if tau_max.shape != (model.nv - 6,):
            raise ValueError(
                f"tau_max_Nm has {tau_max.shape[0]} entries, the model has {model.nv - 6} "
                "actuated joints"
            )
        _check_finite("tau_max_Nm", tau_max)
        if np.any(tau_max <= 0.0):
            raise ValueError("tau_max_Nm must be > 0 [N·m] for every joint")
        if not (math.isfinite(mu) and mu > 0.0):
            raise ValueError(f"mu must be finite and > 0, got {mu}")
        self.model = model
        self.tau_max_Nm = tau_max
        self.mu = float(mu)
        self.regularisation = regularisation if regularisation is not None else Regularisation()
        self.weight_N = float(sum(inertia.mass for inertia in model.inertias)) * float(
            np.linalg.norm(model.gravity.linear)
        )
        self._friction_cache: dict[tuple[object, ...], tuple[FloatArray, FloatArray,
                                                               FloatArray]] = {}
        self._templates: dict[tuple[object, ...], _Template] = {}
        self._force_refs: dict[tuple[object, ...], FloatArray] = {}

    def _friction_rows(self, contacts: Sequence[Contact]) -> tuple[FloatArray, FloatArray,
                                                                  FloatArray]:
        """λ-columns of the friction rows (5k × 3k) and their bounds, cached per contact set."""
        key = tuple(
            (c.name, c.mu, c.fz_min_N, c.fz_max_N, *c.normal_world.tolist()) for c in contacts
        )
        hit = self._friction_cache.get(key)
        if hit is not None:
            return hit
        k = len(contacts)
        G = np.zeros((5 * k, 3 * k))
        lo = np.empty(5 * k)
        up = np.empty(5 * k)
        for i, c in enumerate(contacts):
            Gi, li, ui = friction_block(c, self.mu)
            G[5 * i : 5 * i + 5, 3 * i : 3 * i + 3] = Gi
            lo[5 * i : 5 * i + 5] = li
            up[5 * i : 5 * i + 5] = ui
        if len(self._friction_cache) > 64:
            self._friction_cache.clear()
        self._friction_cache[key] = (G, lo, up)
        return G, lo, up

    def build(
        self,
        data: pin.Data,
        q: FloatArray,
        v: FloatArray,
        contacts: Sequence[Contact],
        tasks_by_level: Sequence[Sequence[Task]],
        terms: DynamicsTerms,
    ) -> WbcProblem:
        """Build the five levels at (q, v).

        Precondition: :func:`wbc.tasks.compute_terms` ran on ``data`` at (q, v) and returned
        ``terms``; the tasks were built from the same data with
        ``VariableLayout(model.nv, len(contacts))``.

        Args:
            data: pinocchio data after compute_terms.
            q: Configuration (checked for NaN/inf, kept in the problem).
            v: Velocity (checked for NaN/inf, kept in the problem).
            contacts: Active contacts (feet and prongs), in the order of λ.
            tasks_by_level: Four task lists for levels 2–5 (torso angular, torso linear, swing
                feet, extra level-5 tasks). The torque-minimisation and force-regularisation
                tasks of level 5 are added here.
            terms: Mass matrix and non-linear effects at (q, v).

        Raises:
            NonFiniteInput: q or v not finite.
            ValueError: wrong number of task levels or task sizes.
        """
        _check_state_and_levels(q, v, "tasks_by_level", tasks_by_level, LEVEL_NAMES[1:], 2)
        model = self.model
        nv = model.nv
        k = len(contacts)
        layout = VariableLayout(nv, k)
        n = layout.n
        na = nv - 6

        # Augmented contact Jacobian (feet and prongs) and drift, world linear rows.
        J_c = np.empty((3 * k, nv))
        drift = np.empty(3 * k)
        for i, c in enumerate(contacts):
            J_c[3 * i : 3 * i + 3] = pin.getFrameJacobian(model, data, c.frame_id, _LWA)[:3]
            drift[3 * i : 3 * i + 3] = pin.getFrameClassicalAcceleration(
                model, data, c.frame_id, _LWA
            ).linear
        M, h = terms.M, terms.h

        # Level 1 equalities: [M_u, -J_cu^T] x = -h_u ; [J_c, 0] x = -J̇_c q̇.
        A1 = np.zeros((6 + 3 * k, n))
        A1[:6, :nv] = M[:6]
        A1[:6, nv:] = -J_c[:, :6].T
        A1[6:, :nv] = J_c
        b1 = np.empty(6 + 3 * k)
        b1[:6] = -h[:6]
        b1[6:] = -drift

        # Level 1 inequalities: friction / normal-force rows then torque bounds.
        T, t0 = torque_map(terms, J_c, layout)
        G, gl, gu = self._friction_rows(contacts)
        C1 = np.zeros((5 * k + na, n))
        C1[: 5 * k, nv:] = G
        C1[5 * k :] = T
        l1 = np.empty(5 * k + na)
        u1 = np.empty(5 * k + na)
        l1[: 5 * k] = gl
        u1[: 5 * k] = gu
        l1[5 * k :] = -self.tau_max_Nm - t0
        u1[5 * k :] = self.tau_max_Nm - t0
        level1 = Level(
            LEVEL_NAMES[0], A1, b1, np.ones(6 + 3 * k), C1, l1, u1,
            ("eom_floating", "contact_accel", "friction", "torque_limits"),
            ((0, 6), (6, 6 + 3 * k), (0, 0), (0, 0)),
            ((0, 0), (0, 0), (0, 5 * k), (5 * k, 5 * k + na)),
        )

        # Level 5: torque minimisation + force regularisation + extra tasks.
        reg = self.regularisation
        tw = reg.torque_weight
        torque_task = Task.equality(
            "torque_min", T, -t0,
            np.full(na, tw, dtype=float) if np.isscalar(tw) else np.asarray(tw),
        )
        force_ref = (
            even_normal_force_reference(contacts, self.weight_N)
            if reg.force_ref_N is None
            else np.asarray(reg.force_ref_N, float)
        )
        if force_ref.shape != (3 * k,):
            raise ValueError(f"force_ref_N must have {3 * k} entries (3 per contact)")
        force_task = contact_force_regularisation_task(layout, force_ref, reg.force_weight)

        levels = [level1]
        for i, tasks in enumerate(tasks_by_level[:3]):
            levels.append(Level.from_tasks(LEVEL_NAMES[i + 1], tasks, n))
        levels.append(
            Level.from_tasks(LEVEL_NAMES[4], [torque_task, force_task, *tasks_by_level[3]], n)
        )
        return WbcProblem(tuple(levels), layout, tuple(contacts), T, t0, q, v)


    # ----------------------------------------------------------------------------------------
    # Fast path: the same five levels from motion rows, one stacked array per tick

    def _template(self, contacts: Sequence[Contact],
                  motion: Sequence[Sequence[MotionRows]]) -> _Template:
        key = (tuple((c.name, c.frame_id, c.mu, c.fz_min_N, *c.normal_world.tolist())
                     for c in contacts),
               tuple(tuple((t.name, t.J.shape[0], t.J.shape[1], float(t.weight)) for t in lv)
                     for lv in motion))
        hit = self._templates.get(key)
        if hit is not None:
            return hit
        nv = self.model.nv
        k = len(contacts)
        n = nv + 3 * k
        na = nv - 6
        reg = self.regularisation
        starts = [0, 6 + 3 * k]
        motion_rows: list[tuple[tuple[int, int], ...]] = []
        eq_rows: list[tuple[tuple[int, int], ...]] = []
        names: list[tuple[str, ...]] = [("eom_floating", "contact_accel", "friction",
                                         "torque_limits")]
        weights = [np.ones(6 + 3 * k)]
        for lv in motion:
            spans = []
            rel = []
            r0 = starts[-1]
            for t in lv:
                m = t.J.shape[0]
                spans.append((r0, r0 + m))
                rel.append((r0 - starts[-1], r0 - starts[-1] + m))
                weights.append(np.full(m, float(t.weight)))
                r0 += m
            motion_rows.append(tuple(spans))
            eq_rows.append(tuple(rel))
            names.append(tuple(t.name for t in lv))
            starts.append(r0)
        tw = reg.torque_weight
        weights.append(np.full(na, tw, dtype=float) if np.isscalar(tw)
                       else np.asarray(tw, float).reshape(na))
        fw = reg.force_weight
        weights.append(np.full(3 * k, fw, dtype=float) if np.isscalar(fw)
                       else np.asarray(fw, float).reshape(3 * k))
        names.append(("torque_min", "force_reg"))
        eq_rows.append(((0, na), (na, na + 3 * k)))
        m_total = starts[-1] + na + 3 * k
        starts.append(m_total)
        A = np.zeros((m_total, n))
        A[m_total - 3 * k:, nv:] = np.eye(3 * k)
        G, gl, gu = self._friction_rows(contacts)
        C = np.zeros((5 * k + na, n))
        C[: 5 * k, nv:] = G
        lb = np.empty(5 * k + na)
        ub = np.empty(5 * k + na)
        lb[: 5 * k] = gl
        ub[: 5 * k] = gu
        empty_C = np.zeros((0, n))
        empty_C.flags.writeable = False
        empty_rows = np.zeros(0)
        empty_rows.flags.writeable = False
        w = np.concatenate(weights)
        w.flags.writeable = False
        tmpl = _Template(A, w, C, lb, ub, tuple(starts),
                         tuple(motion_rows), tuple(names), tuple(eq_rows), empty_C, empty_rows)
        if len(self._templates) > 64:
            self._templates.clear()
        self._templates[key] = tmpl
        return tmpl

    def force_reference(self, contacts: Sequence[Contact],
                        ext_force_world_N: FloatArray | None = None) -> FloatArray:
        """Level 5's reference contact forces (3k,), world [N].

        The regularisation's ``force_ref_N``, or the weight shared along the normals; with an
        external force, ``share_i (weight − F)``: the push split in proportion to the normal
        shares, every contact at the same fraction of its cone.
        """
        reg = self.regularisation
        k = len(contacts)
        if reg.force_ref_N is None:
            ref = self._force_ref(contacts).copy()
        else:
            ref = np.array(reg.force_ref_N, dtype=float)
            if ref.shape != (3 * k,):
                raise ValueError(f"force_ref_N must have {3 * k} entries (3 per contact)")
        if ext_force_world_N is not None and k:
            r3 = ref.reshape(k, 3)
            share = np.array([float(c.normal_world @ r3[i]) for i, c in enumerate(contacts)])
            total = float(share.sum())
            if total > 1e-9:
                r3 -= np.outer(share / total, np.asarray(ext_force_world_N, dtype=float))
        return ref

    def _force_ref(self, contacts: Sequence[Contact]) -> FloatArray:
        key = tuple((c.name, c.fz_max_N) for c in contacts)
        hit = self._force_refs.get(key)
        if hit is None:
            hit = even_normal_force_reference(contacts, self.weight_N)
            if len(self._force_refs) > 256:
                self._force_refs.clear()
            self._force_refs[key] = hit
        return hit

    def build_rows(
        self,
        data: pin.Data,
        q: FloatArray,
        v: FloatArray,
        contacts: Sequence[Contact],
        motion: Sequence[Sequence[MotionRows]],
        M: FloatArray,
        h: FloatArray,
        ext_wrench_base: FloatArray | None = None,
        ext_force_world_N: FloatArray | None = None,
    ) -> WbcProblem:
        """Build the same five levels as :meth:`build` from motion rows, with fewer operations.

        The levels' A, b, w are views into one :class:`StackedRows` built from a per-contact-set
        template (fresh arrays every call: nothing of a previous problem is overwritten).

        Precondition: :func:`wbc.tasks.compute_terms` (or ``pin.computeAllTerms`` and
        ``pin.updateFramePlacements``) ran on ``data`` at (q, v); ``M`` is the symmetric mass
        matrix and ``h`` the non-linear effects there.

        Args:
            data: pinocchio data at (q, v).
            q: Configuration (checked for NaN/inf, kept in the problem).
            v: Velocity (checked for NaN/inf, kept in the problem).
            contacts: Active contacts (feet and prongs), in the order of λ.
            motion: Three lists of motion rows (levels 2–4: torso angular, torso linear,
                swing feet). Level 5 is torque minimisation and force regularisation.
            M: Mass matrix (nv × nv), symmetric.
            h: Non-linear effects (nv,) [N, N·m].
            ext_wrench_base: Estimated external wrench on the base (6,): force [N] and
                moment about the base origin [N·m], both in the base frame (the generalized
                force on the free-flyer rows). It enters the floating-base rows of the
                dynamics, so the contact forces of the solution resist it.
            ext_force_world_N: The same force in the world frame [N]: the force
                regularisation's reference then shares ``weight − force`` among the contacts
                in proportion to their normal shares (every contact at the same fraction of
                its cone), instead of the weight alone. Without it, the reference carries the
                weight only.

        Raises:
            NonFiniteInput: q or v not finite.
            ValueError: not three motion levels, or a force reference of the wrong size.
        """
        _check_state_and_levels(q, v, "motion", motion, LEVEL_NAMES[1:4], 2)
        model = self.model
        nv = model.nv
        k = len(contacts)
        tmpl = self._template(contacts, motion)
        st = tmpl.starts
        A = tmpl.A.copy()
        b = np.empty(st[-1])
        m0 = 6 + 3 * k
        # Augmented contact Jacobian (feet and prongs) straight into the level-1 rows.
        Jc = A[6:m0, :nv]
        for i, c in enumerate(contacts):
            fid = c.frame_id
            Jc[3 * i : 3 * i + 3] = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
            b[6 + 3 * i : 9 + 3 * i] = pin.getFrameClassicalAcceleration(
                model, data, fid, _LWA).linear
        np.negative(b[6:m0], out=b[6:m0])
        A[:6, :nv] = M[:6]
        A[:6, nv:] = -Jc[:, :6].T
        np.negative(h[:6], out=b[:6])
        if ext_wrench_base is not None:
            b[:6] += ext_wrench_base
        for lv, spans in zip(motion, tmpl.motion_rows, strict=True):
            for t, (r0, r1) in zip(lv, spans, strict=True):
                A[r0:r1, : t.J.shape[1]] = t.J
                b[r0:r1] = t.rhs
        t_a, t_b = st[4], st[5] - 3 * k
        T = A[t_a:t_b]
        T[:, :nv] = M[6:]
        T[:, nv:] = -Jc[:, 6:].T
        t0 = h[6:]
        np.negative(t0, out=b[t_a:t_b])
        b[t_b:] = self.force_reference(contacts, ext_force_world_N)
        C = tmpl.C.copy()
        C[5 * k :] = T
        lb = tmpl.lb.copy()
        ub = tmpl.ub.copy()
        ub[4 : 5 * k : 5] = [c.fz_max_N for c in contacts]
        np.subtract(-self.tau_max_Nm, t0, out=lb[5 * k :])
        np.subtract(self.tau_max_Nm, t0, out=ub[5 * k :])
        w = tmpl.w
        e_C, e_r = tmpl.empty_C, tmpl.empty_rows
        levels = [Level(LEVEL_NAMES[0], A[:m0], b[:m0], w[:m0], C, lb, ub, tmpl.task_names[0],
                        ((0, 6), (6, m0), (0, 0), (0, 0)),
                        ((0, 0), (0, 0), (0, 5 * k), (5 * k, 5 * k + nv - 6)))]
        for i in range(1, 5):
            a0, a1 = st[i], st[i + 1]
            levels.append(Level(LEVEL_NAMES[i], A[a0:a1], b[a0:a1], w[a0:a1], e_C, e_r, e_r,
                                tmpl.task_names[i], tmpl.eq_rows[i - 1],
                                ((0, 0),) * len(tmpl.task_names[i])))
        return WbcProblem(tuple(levels), VariableLayout(nv, k), tuple(contacts), T.copy(),
                          t0.copy(), q, v, StackedRows(A, b, w, st))


def build_levels(
    model: pin.Model,
    data: pin.Data,
    q: FloatArray,
    v: FloatArray,
    contacts: Sequence[Contact],
    tasks_by_level: Sequence[Sequence[Task]],
    tau_max: FloatArray,
    mu: float,
    terms: DynamicsTerms,
    regularisation: Regularisation | None = None,
) -> WbcProblem:
    """One-shot form of :meth:`LevelBuilder.build` (a loop should keep one LevelBuilder)."""
    return LevelBuilder(model, tau_max, mu, regularisation).build(
        data, q, v, contacts, tasks_by_level, terms
    )
