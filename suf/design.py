"""Prong design (Eq. 6): maximise the SUF over feet (x_f, y_f) and base height b_z.

Set-up (Sec. III and V of the paper, our reading of it):

* ANYmal B + Kinova, base level at (0, 0, b_z) in world, feet symmetric at (±x_f, ±y_f, 0),
  legs by position IK; the arm's end-effector at (0.8, 0.2, 0.4) m world by arm IK (from
  the description's standing arm pose; joint limits respected).
* With prongs: two prongs on the base x axis at x = ±0.2155 m (as far apart as the torso
  allows, from the robot description) whose length matches the base height, so their contact
  points are (±0.2155, 0, −b_z) in the base frame.
* SUF: the exact method (it is exact and runs in milliseconds; the paper used affine, which is
  also reported at the optima). Search: a grid over the box, then Nelder-Mead from the best.
* Torque limits: "urdf" = the URDF efforts (legs 80 N·m, Kinova 40/80/40/20/20/20 N·m);
  "legs40" = the robot description's leg limit 40 N·m (ANYdrive command effort), arm as URDF;
  "legs40_armx10" = legs 40 N·m and the arm's limits ×10, a labelled what-if that removes the
  wrist cap so that the legs are what limits (where prongs can help).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import minimize

from hal.description import load_description
from suf.exact import ExactSolver
from suf.kinematics import solve_ik
from suf.models import ARM_END_EFFECTOR, FEET, foot_contacts, load_model
from suf.problem import ContactPoint, ProblemBuilder
from suf.result import SufResult
from suf.robust import AffineSolver

FloatArray = npt.NDArray[np.float64]

EE_TARGET_M = np.array([0.8, 0.2, 0.4])
BOUNDS = {"x_f": (0.20, 0.55), "y_f": (0.10, 0.40), "b_z": (0.28, 0.56)}
#: Torque-limit sets of the study (see the module docstring).
LIMIT_SETS = ("urdf", "legs40", "legs40_armx10")
_SIGN = {"LF_FOOT": (1, 1), "LH_FOOT": (-1, 1), "RF_FOOT": (1, -1), "RH_FOOT": (-1, -1)}


@dataclass
class DesignPoint:
    """SUF at one design (x_f, y_f, b_z) [m]; ``ok`` False if the IK missed."""

    x_f: float
    y_f: float
    b_z: float
    suf_N: float
    ok: bool
    q: FloatArray
    result: SufResult | None


class DesignEvaluator:
    """Evaluates SUF(x_f, y_f, b_z) for one prong setting and one torque-limit set."""

    def __init__(self, prongs: bool, limits: str = "urdf") -> None:
        self.model = load_model("anymal-kinova.urdf")
        self.data = self.model.createData()
        desc = load_description("anymal_b_kinova")
        self.q_stand = desc.q_stand_pinocchio.copy()
        if limits == "urdf":
            tau = np.asarray(self.model.effortLimit[6:], dtype=float)
        elif limits in ("legs40", "legs40_armx10"):
            tau = np.asarray(self.model.effortLimit[6:], dtype=float).copy()
            tau[:12] = desc.tau_max_Nm[:12]
            if limits == "legs40_armx10":
                tau[12:] *= 10.0
        else:
            raise ValueError(f"limits: expected one of {LIMIT_SETS}, got {limits!r}")
        self.tau_max = tau
        self.limits = limits
        self.prongs = prongs
        self.prong_x = [float(p.tip_position_m[0]) for p in desc.prongs]
        self.solver = ExactSolver()
        self._builders: dict[float, ProblemBuilder] = {}
        self.evaluations = 0
        self._last_arm: FloatArray | None = None
        rng = np.random.default_rng(12345)
        lo = self.model.lowerPositionLimit[19:]
        hi = self.model.upperPositionLimit[19:]
        lo = np.maximum(lo, -np.pi)
        hi = np.minimum(hi, 2 * np.pi)
        self._fixed_seeds = [rng.uniform(lo, hi) for _ in range(8)]

    def contacts(self, b_z: float) -> tuple[ContactPoint, ...]:
        """Feet, plus the prongs of length b_z (contact points on the ground)."""
        feet = foot_contacts()
        if not self.prongs:
            return feet
        return feet + tuple(
            ContactPoint(parent="base", position_m=np.array([x, 0.0, -b_z]),
                         name=f"prong{i}") for i, x in enumerate(self.prong_x))

    def builder(self, b_z: float) -> ProblemBuilder:
        """Problem builder for this base height (prong length = b_z)."""
        key = round(b_z, 9) if self.prongs else 0.0
        if key not in self._builders:
            if len(self._builders) > 64:
                self._builders.clear()
            self._builders[key] = ProblemBuilder(self.model, self.contacts(b_z),
                                                 ARM_END_EFFECTOR, 0.7, self.tau_max)
        return self._builders[key]

    def configuration(self, x_f: float, y_f: float, b_z: float) -> tuple[FloatArray, float]:
        """IK configuration and its largest position error [m].

        The arm IK starts from the last arm posture that reached the target (continuity along
        the search), then from the standing arm pose, then from fixed seeded postures.
        """
        q = self.q_stand.copy()
        q[:3] = (0.0, 0.0, b_z)
        q[3:7] = (0.0, 0.0, 0.0, 1.0)
        targets = {f: np.array([sx * x_f, sy * y_f, 0.0]) for f, (sx, sy) in _SIGN.items()}
        targets[ARM_END_EFFECTOR] = EE_TARGET_M
        best: tuple[FloatArray, float] | None = None
        for seed in self._arm_seeds():
            q[19:] = seed
            qs, res = solve_ik(self.model, self.data, q, targets, max_iter=100)
            if best is None or res < best[1]:
                best = (qs, res)
            if res < 1e-4:
                self._last_arm = qs[19:].copy()
                break
        assert best is not None
        return best

    def _arm_seeds(self) -> list[FloatArray]:
        seeds = [] if self._last_arm is None else [self._last_arm]
        return [*seeds, self.q_stand[19:], *self._fixed_seeds]

    def evaluate(self, x_f: float, y_f: float, b_z: float) -> DesignPoint:
        """Exact SUF [N] at this design (0 if the IK misses by more than 1 mm)."""
        self.evaluations += 1
        q, res = self.configuration(x_f, y_f, b_z)
        legs = q[7:19] - self.q_stand[7:19]
        if res > 1e-3 or np.abs(legs).max() > 2.0:
            return DesignPoint(x_f, y_f, b_z, 0.0, False, q, None)
        r = self.solver.solve(self.builder(b_z).build(q))
        return DesignPoint(x_f, y_f, b_z, r.suf_N, True, q, r)


def _optimise(ev: DesignEvaluator, fixed_bz: float | None, n_grid: int,
              progress: str | None) -> DesignPoint:
    """Grid over the box (b_z fixed if given), then Nelder-Mead from the best point."""
    xs = np.linspace(*BOUNDS["x_f"], n_grid)
    ys = np.linspace(*BOUNDS["y_f"], n_grid)
    zs = [fixed_bz] if fixed_bz is not None else np.linspace(*BOUNDS["b_z"], n_grid)
    best: DesignPoint | None = None
    total = len(xs) * len(ys) * len(zs)
    k = 0
    for z in zs:
        for x in xs:
            for y in ys:
                p = ev.evaluate(float(x), float(y), float(z))
                k += 1
                if p.ok and (best is None or p.suf_N > best.suf_N):
                    best = p
                if progress is not None and k % 10 == 0:
                    sys.stderr.write(f"\r{progress}: grid {k}/{total}")
    if best is None:
        if progress is not None:
            sys.stderr.write(f"\r{progress}: no reachable design" + " " * 20 + "\n")
        z0 = float(zs[0])
        return DesignPoint(float(xs[0]), float(ys[0]), z0, 0.0, False, ev.q_stand, None)
    lo = np.array([BOUNDS["x_f"][0], BOUNDS["y_f"][0], BOUNDS["b_z"][0]])
    hi = np.array([BOUNDS["x_f"][1], BOUNDS["y_f"][1], BOUNDS["b_z"][1]])

    def neg(v: FloatArray) -> float:
        full = np.array([v[0], v[1], fixed_bz if fixed_bz is not None else v[2]])
        if np.any(full < lo) or np.any(full > hi):
            return 0.0
        return -ev.evaluate(*map(float, full)).suf_N

    x0 = np.array([best.x_f, best.y_f] + ([] if fixed_bz is not None else [best.b_z]))
    step = np.array([0.03, 0.03] + ([] if fixed_bz is not None else [0.03]))
    simplex = np.vstack([x0] + [x0 + np.diag(step)[i] for i in range(x0.size)])
    opt = minimize(neg, x0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-3,
                            "maxfev": 80})
    v = opt.x
    full = (float(v[0]), float(v[1]), float(fixed_bz if fixed_bz is not None else v[2]))
    refined = ev.evaluate(*full)
    if progress is not None:
        sys.stderr.write(f"\r{progress}: done ({ev.evaluations} evaluations)" + " " * 10 + "\n")
    return refined if refined.ok and refined.suf_N >= best.suf_N else best


def run_design(out_dir: Path, quick: bool = False, progress: bool = True,
               rrd: bool = True) -> dict[str, Any]:
    """Eq. 6 optima, the SUF-vs-base-height curves (Fig. 5) and Fig. 3; returns the numbers."""
    out_dir.mkdir(parents=True, exist_ok=True)
    n_grid = 4 if quick else 7
    heights = np.linspace(BOUNDS["b_z"][0], BOUNDS["b_z"][1], 5 if quick else 15)
    optima: dict[str, Any] = {}
    curves: dict[str, Any] = {"b_z": heights.tolist()}
    evaluations = 0
    for limits in LIMIT_SETS:
        for prongs in (False, True):
            key = f"{limits}/{'prongs' if prongs else 'no prongs'}"
            ev = DesignEvaluator(prongs, limits)
            best = _optimise(ev, None, n_grid, key if progress else None)
            aff = AffineSolver().solve(ev.builder(best.b_z).build(best.q))
            assert best.result is not None
            optima[key] = {"x_f": best.x_f, "y_f": best.y_f, "b_z": best.b_z,
                           "suf_exact_N": best.suf_N, "suf_affine_N": aff.suf_N,
                           "worst_direction": best.result.direction.tolist(),
                           "binding": _binding(ev, best)}
            curve = []
            for i, z in enumerate(heights):
                p = _optimise(ev, float(z), max(3, n_grid - 2),
                              f"{key} b_z {i + 1}/{heights.size}" if progress else None)
                curve.append(p.suf_N if p.ok else 0.0)
            curves[key] = curve
            evaluations += ev.evaluations
    gains = {}
    for limits in LIMIT_SETS:
        a = np.array(curves[f"{limits}/no prongs"])
        b = np.array(curves[f"{limits}/prongs"])
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(a > 0, b / a - 1.0, np.nan)
        gains[limits] = {"max_gain": float(np.nanmax(g)),
                         "at_b_z": float(heights[int(np.nanargmax(g))])}
    fig3 = _fig3_case(n_grid + 2, "Fig. 3 stance" if progress else None)
    evaluations += fig3.evaluations
    figs = [str(_plot_fig5(curves, heights, out_dir))]
    figs.append(str(_plot_fig3(fig3, out_dir)))
    if rrd:
        figs.append(str(_rerun_fig3(fig3, out_dir)))
    lines = ["Eq. 6 optima (exact SUF; affine at the same design):"]
    for k, o in optima.items():
        lines.append(f"  {k:<22} x_f {o['x_f']:.3f} m  y_f {o['y_f']:.3f} m  b_z {o['b_z']:.3f} m"
                     f"  SUF {o['suf_exact_N']:.1f} N (affine {o['suf_affine_N']:.1f} N)"
                     f"  binding: {o['binding']}")
    for lim, gn in gains.items():
        lines.append(f"  {lim}: largest prong gain over the height curve "
                     f"{100 * gn['max_gain']:+.1f} % at b_z = {gn['at_b_z']:.3f} m")
    lines.append(f"  Fig. 3 stance ({fig3.limits}, x_f {fig3.x_f:.3f} m, y_f {fig3.y_f:.3f} m, "
                 f"b_z {fig3.b_z:.3f} m): SUF {fig3.no_prongs.suf_N:.1f} N without prongs, "
                 f"{fig3.prongs.suf_N:.1f} N with ({100 * fig3.gain:+.1f} %)")
    best_key = max(optima, key=lambda k: optima[k]["suf_exact_N"])
    real_key = max((k for k in optima if not k.startswith("legs40_armx10")),
                   key=lambda k: optima[k]["suf_exact_N"])
    b, br = optima[best_key], optima[real_key]
    top_gain = max(gains, key=lambda k: gains[k]["max_gain"])
    what_if = " (what-if)" if best_key.startswith("legs40_armx10") else ""
    total = (f"Total: {len(optima)} optimal designs ({len(LIMIT_SETS)} torque-limit sets x "
             f"with/without prongs) from {evaluations} evaluated designs; best {best_key}"
             f"{what_if}: SUF {b['suf_exact_N']:.1f} N at x_f {b['x_f']:.3f} m, y_f "
             f"{b['y_f']:.3f} m, b_z {b['b_z']:.3f} m; best with the real arm limits "
             f"{real_key}: {br['suf_exact_N']:.1f} N; largest prong gain "
             f"{100 * gains[top_gain]['max_gain']:+.1f} % ({top_gain}, b_z = "
             f"{gains[top_gain]['at_b_z']:.3f} m)")
    lines.append(total)
    fig3_json = {"limits": fig3.limits, "x_f": fig3.x_f, "y_f": fig3.y_f, "b_z": fig3.b_z,
                 "suf_no_prongs_N": fig3.no_prongs.suf_N, "suf_prongs_N": fig3.prongs.suf_N,
                 "binding_no_prongs": fig3.binding_no_prongs,
                 "binding_prongs": fig3.binding_prongs}
    return {"summary": "\n".join(lines), "total": total, "n_evaluations": evaluations,
            "best": {"design": best_key, **b}, "optima": optima, "curves": curves,
            "gains": gains, "fig3": fig3_json, "figures": figs}


@dataclass
class Fig3Case:
    """One stance seen with and without prongs (same q): where the prongs change the RFP.

    Attributes:
        limits: Torque-limit set (see :data:`LIMIT_SETS`).
        x_f, y_f, b_z: The stance [m].
        no_prongs: SUF at q on the four feet.
        prongs: SUF at the same q on the four feet and both prongs.
        evaluations: Designs evaluated to find it.
        binding_no_prongs, binding_prongs: What limits the SUF in each (see ``_binding``).
    """

    limits: str
    x_f: float
    y_f: float
    b_z: float
    no_prongs: DesignPoint
    prongs: DesignPoint
    evaluations: int
    binding_no_prongs: str = ""
    binding_prongs: str = ""

    @property
    def gain(self) -> float:
        """SUF with prongs / without − 1 (0 if the SUF without prongs is 0)."""
        n = self.no_prongs.suf_N
        return self.prongs.suf_N / n - 1.0 if n > 0 else 0.0


FIG3_LIMITS = "legs40"
"""Fig. 3's torque limits: the description's 40 N·m legs, arm URDF (where legs can bind)."""


def _fig3_case(n_grid: int, progress: str | None) -> Fig3Case:
    """The stance at the lowest base height where adding the prongs raises the SUF most.

    With the URDF limits the Kinova wrist caps the SUF at every design, so the two RFPs of the
    paper's Fig. 3 would look the same; with 40 N·m legs at a low base height the leg torques
    bind and the prongs carry part of the load. Feet on an ``n_grid`` × ``n_grid`` grid of the
    design box, b_z = its lower bound; both SUFs at the same configuration.
    """
    ev_p = DesignEvaluator(True, FIG3_LIMITS)
    ev_n = DesignEvaluator(False, FIG3_LIMITS)
    b_z = BOUNDS["b_z"][0]
    best: Fig3Case | None = None
    xs = np.linspace(*BOUNDS["x_f"], n_grid)
    ys = np.linspace(*BOUNDS["y_f"], n_grid)
    for x in xs:
        for y in ys:
            p = ev_p.evaluate(float(x), float(y), b_z)
            if not p.ok:
                continue
            r = ev_n.solver.solve(ev_n.builder(b_z).build(p.q))
            n = DesignPoint(p.x_f, p.y_f, b_z, r.suf_N, True, p.q, r)
            case = Fig3Case(FIG3_LIMITS, p.x_f, p.y_f, b_z, n, p, 0)
            if best is None or case.gain > best.gain:
                best = case
    if best is None:
        raise RuntimeError(f"Fig. 3: no reachable stance at b_z = {b_z} m")
    best.evaluations = ev_p.evaluations
    best.binding_no_prongs = _binding(ev_n, best.no_prongs)
    best.binding_prongs = _binding(ev_p, best.prongs)
    if progress is not None:
        sys.stderr.write(f"{progress}: x_f {best.x_f:.3f} m, y_f {best.y_f:.3f} m, "
                         f"gain {100 * best.gain:+.1f} %\n")
    return best


def _binding(ev: DesignEvaluator, p: DesignPoint) -> str:
    """Which constraints are active at the worst force: torque rows (joint names) or friction."""
    assert p.result is not None
    prob = ev.builder(p.b_z).build(p.q)
    from suf.lp import SupportLP

    lp = SupportLP(ray=True)
    lp.load(prob)
    out = lp.ray(p.result.direction)
    tau = prob.torques(out.F, out.lam)
    names = [ev.model.names[j] for j in range(2, ev.model.njoints)]
    sat = [names[i] for i in np.flatnonzero(np.abs(tau) >= prob.tau_max * (1 - 1e-6))]
    fr = prob.A_lam[:prob.n_friction_rows] @ out.lam
    n_fric = int(np.sum(fr >= -1e-6 * max(1.0, float(np.abs(out.lam).max()))))
    parts = []
    if sat:
        parts.append("torque " + ",".join(sat))
    if n_fric:
        parts.append(f"{n_fric} friction/unilateral rows")
    return "; ".join(parts) or "none"


_LIMIT_TITLES = {"urdf": "URDF limits (legs 80 N·m, wrist 20 N·m)",
                 "legs40": "legs 40 N·m (description), arm URDF",
                 "legs40_armx10": "what-if: legs 40 N·m, arm limits ×10"}


def _plot_fig5(curves: dict[str, Any], heights: FloatArray, out_dir: Path) -> Path:
    """Fig. 5: SUF vs base height (axis from 0 N) and the prongs' gain [%] below it.

    The two curves often coincide (the wrist or friction limits the SUF, not the legs), so
    they differ in line style and marker (solid line with filled circles, dashed line with
    open squares on top) and the gain panel shows the difference at its own scale.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 6.6), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1.0]})
    top = max(max(curves[f"{lim}/{k}"]) for lim in LIMIT_SETS for k in ("prongs", "no prongs"))
    for col, lim in enumerate(LIMIT_SETS):
        ax, gx = axes[0, col], axes[1, col]
        no = np.asarray(curves[f"{lim}/no prongs"], dtype=float)
        yes = np.asarray(curves[f"{lim}/prongs"], dtype=float)
        ax.plot(heights, no, "-", color="tab:blue", marker="o", ms=7, lw=2.5,
                label="no prongs", zorder=2)
        ax.plot(heights, yes, "--", color="tab:orange", marker="s", ms=10, mfc="none",
                mew=1.8, lw=1.8, label="prongs (length = b_z)", zorder=3)
        ax.set_ylim(0.0, 1.1 * top)
        ax.set_title(_LIMIT_TITLES[lim], fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=9)
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = np.where(no > 0, 100.0 * (yes / no - 1.0), np.nan)
        gx.axhline(0.0, color="k", lw=0.8)
        gx.plot(heights, gain, "-", color="tab:green", marker="D", ms=5)
        span = max(1.0, float(np.nanmax(np.abs(gain))) if np.any(np.isfinite(gain)) else 1.0)
        gx.set_ylim(-0.15 * span, 1.15 * span)
        gx.set_xlabel("base height b_z [m]")
        gx.grid(alpha=0.3)
    axes[0, 0].set_ylabel("SUF [N] (feet optimised per height)")
    axes[1, 0].set_ylabel("prong gain [%]")
    fig.suptitle("Fig. 5: SUF vs base height, end-effector at (0.8, 0.2, 0.4) m; "
                 "below: SUF with prongs / without − 1")
    fig.tight_layout()
    path = out_dir / "suf_fig5_height.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _rfp(p: DesignPoint, prongs: bool, limits: str) -> tuple[FloatArray, Any]:
    """Vertices [N] and triangles of the complete RFP at design point ``p``."""
    ev = DesignEvaluator(prongs, limits)
    prob = ev.builder(p.b_z).build(p.q)
    res = ExactSolver().solve(prob, complete=True)
    assert res.polytope is not None
    return res.polytope.vertices, res.polytope.triangles


def _fig3_panels(case: Fig3Case) -> list[tuple[str, bool, DesignPoint]]:
    """(label, with prongs, point) of the two panels of Fig. 3."""
    return [("no prongs", False, case.no_prongs), ("prongs", True, case.prongs)]


def _plot_fig3(case: Fig3Case, out_dir: Path) -> Path:
    """Fig. 3: the RFP and the SUF sphere of one stance, without and with the prongs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(11, 6.2))
    panels = [(label, prongs, p, *_rfp(p, prongs, case.limits))
              for label, prongs, p in _fig3_panels(case)]
    lim = min(400.0, max(float(np.abs(v).max()) for *_, v, _t in panels))
    for k, (label, prongs, p, verts, tris) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(verts[tris], alpha=0.25, facecolor="tab:blue",
                                             edgecolor="k", linewidths=0.3))
        u, v = np.mgrid[0:2 * np.pi:30j, 0:np.pi:15j]
        r = p.suf_N
        ax.plot_wireframe(r * np.cos(u) * np.sin(v), r * np.sin(u) * np.sin(v), r * np.cos(v),
                          color="tab:red", linewidth=0.4)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
        ax.set_box_aspect((1.0, 1.0, 1.0))
        ax.set_xlabel("F_x [N]")
        ax.set_ylabel("F_y [N]")
        ax.set_zlabel("F_z [N]")
        binding = case.binding_prongs if prongs else case.binding_no_prongs
        ax.set_title(f"{label}: SUF {p.suf_N:.1f} N\nbinding: {binding}", fontsize=9)
    fig.suptitle(f"Fig. 3: RFP at the end-effector (blue) and SUF sphere (red)\n"
                 f"{_LIMIT_TITLES[case.limits]}; one stance: x_f {case.x_f:.2f} m, "
                 f"y_f {case.y_f:.2f} m, b_z {case.b_z:.2f} m", fontsize=11)
    clipped = " Axes clipped at 400 N." if lim >= 400.0 else ""
    fig.text(0.5, 0.012,
             f"At this low, wide stance the prongs raise the SUF by {100 * case.gain:+.0f} %: "
             "they take load off the legs, whose 40 N·m torques bind without them.\nWith the "
             "URDF limits the Kinova wrist (20 N·m) caps the SUF at every design, so the RFPs "
             f"at the Eq. 6 optima are the same with and without prongs (docs/suf.md).{clipped}",
             ha="center", fontsize=9)
    # explicit margins: tight_layout ignores the suptitle's two lines next to 3-D axes
    fig.subplots_adjust(left=0.0, right=0.95, top=0.84, bottom=0.08, wspace=0.05)
    path = out_dir / "suf_fig3_rfp.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _rerun_fig3(case: Fig3Case, out_dir: Path) -> Path:
    """Fig. 3 as Rerun Mesh3D (RFP) + Ellipsoids3D (SUF sphere), saved to an .rrd file.

    The RFP is drawn at the end-effector with a 'stiffness' of 1000 N/m (as in the paper).
    Analytics are disabled in a private config dir; nothing is sent over the network.
    """
    cfg = tempfile.mkdtemp(prefix="suf_rerun_cfg_")
    os.environ["XDG_CONFIG_HOME"] = cfg
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if Path(exe).exists():
        subprocess.run([exe, "analytics", "disable"], env={**os.environ}, timeout=30,
                       capture_output=True, check=False)
    import rerun as rr

    rec = rr.RecordingStream("prong_suf_design", send_properties=False)
    path = out_dir / "suf_fig3_rfp.rrd"
    rec.save(str(path))
    for _label, prongs, p in _fig3_panels(case):
        verts, tris = _rfp(p, prongs, case.limits)
        ent = "prongs" if prongs else "no_prongs"
        centre = EE_TARGET_M
        rec.log(f"{ent}/rfp", rr.Mesh3D(vertex_positions=centre + verts / 1000.0,
                                        triangle_indices=tris,
                                        albedo_factor=[0.2, 0.4, 0.9, 0.4]))
        rec.log(f"{ent}/suf_sphere", rr.Ellipsoids3D(centers=[centre],
                                                     half_sizes=[[p.suf_N / 1000.0] * 3],
                                                     colors=[[230, 50, 50]]))
        model = load_model("anymal-kinova.urdf")
        data = model.createData()
        pin.framesForwardKinematics(model, data, p.q)
        pts = [data.oMf[model.getFrameId(f)].translation for f in (*FEET, ARM_END_EFFECTOR)]
        pts.append(p.q[:3])
        rec.log(f"{ent}/robot_points", rr.Points3D(np.array(pts), radii=0.02))
    rec.flush()
    return path
