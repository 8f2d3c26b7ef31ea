"""Table I and Fig. 4: time and accuracy of every SUF method on seeded random configurations.

Scenarios: teleoperation (ANYmal B, three stance feet, the fourth foot is the end-effector)
and manipulation (ANYmal B + Kinova, four feet, the arm's end-effector), each without and with
the two prongs (sampling: :mod:`suf.scenarios`). Limits: the URDF efforts. pycapacity's
iterative convex-hull method (a peer a user would pick) is timed on the same problems.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from suf.methods import METHODS, make_solver
from suf.models import load_model
from suf.problem import ProblemBuilder, SufProblem
from suf.scenarios import sample_configurations

FloatArray = npt.NDArray[np.float64]


def pycapacity_suf(prob: SufProblem, tol: float = 1e-3) -> tuple[float, float]:
    """SUF [N] and time [ms] with pycapacity's iterative convex-hull method.

    ``x = F`` with ``A = I``, ``B = [I 0]`` on ``y = (F, λ)``, the equalities as ``G_eq y =
    h_eq`` and the inequalities as ``G_in y ≤ h_in`` (so its bias sign quirk, ``A x = B y −
    bias`` against the docstring's ``+ bias``, does not arise). ``y`` bounds: the LP force bound.
    """
    from pycapacity.algorithms import iterative_convex_hull_method

    m = prob.n_lambda
    L = 3 + m
    bnd = prob.force_bound_N
    t0 = time.perf_counter()
    B = np.zeros((3, L))
    B[:, :3] = np.eye(3)
    out = iterative_convex_hull_method(
        np.eye(3), B, -bnd * np.ones(L), bnd * np.ones(L), tol,
        G_in=np.hstack([prob.A_F, prob.A_lam]), h_in=prob.b,
        G_eq=np.hstack([prob.H, prob.G]), h_eq=prob.g)
    H, d = np.asarray(out[1]), np.asarray(out[2]).reshape(-1)
    suf = float(np.min(d / np.linalg.norm(H, axis=1)))
    return suf, (time.perf_counter() - t0) * 1e3


def _stats(x: list[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "iqr": float(q3 - q1), "min": float(a.min()),
            "max": float(a.max())}


def run_bench(n_configs: int = 30, seed: int = 0, out_dir: Path | None = None,
              n_directions: int = 1024, progress: bool = True,
              with_pycapacity: bool = True) -> dict[str, Any]:
    """Run the benchmark; returns {"table": str, "cases": {...}, "figure": path}.

    Times are wall-clock per call [ms] (matrices given, except ``build``); relative SUF is
    method / exact.
    """
    methods = list(METHODS)
    cases: dict[str, Any] = {}
    rel_for_fig: dict[str, dict[str, list[float]]] = {}
    for scenario in ("teleoperation", "manipulation"):
        for prongs in (False, True):
            key = f"{scenario}{' + prongs' if prongs else ''}"
            solvers = {m: make_solver(m, n_directions) for m in methods}
            times: dict[str, list[float]] = {m: [] for m in [*methods, "build", "pycapacity"]}
            rel: dict[str, list[float]] = {m: [] for m in [*methods, "pycapacity"]}
            sufs: list[float] = []
            it = sample_configurations(scenario, prongs, seed)
            builders: dict[tuple[Any, ...], ProblemBuilder] = {}
            n_infeasible = 0
            rejected = 0
            while len(sufs) < n_configs:
                s, rejected = next(it)
                bkey = (s.urdf, s.end_effector, tuple(c.label() for c in s.contacts))
                if bkey not in builders:
                    builders[bkey] = ProblemBuilder(load_model(s.urdf), s.contacts,
                                                    s.end_effector, 0.7)
                b = builders[bkey]
                t0 = time.perf_counter()
                prob = b.build(s.q)
                t_build = (time.perf_counter() - t0) * 1e3
                ex = solvers["exact"].solve(prob)
                if ex.status != "optimal":
                    n_infeasible += 1
                    continue
                times["build"].append(t_build)
                sufs.append(ex.suf_N)
                for m in methods:
                    r = ex if m == "exact" else solvers[m].solve(prob)
                    if m == "exact":
                        r = solvers[m].solve(prob)  # time a second, independent call too
                    times[m].append(r.time_ms)
                    rel[m].append(r.suf_N / ex.suf_N)
                if with_pycapacity:
                    ps, pt = pycapacity_suf(prob)
                    times["pycapacity"].append(pt)
                    rel["pycapacity"].append(ps / ex.suf_N)
                if progress:
                    sys.stderr.write(f"\r{key}: {len(sufs)}/{n_configs}")
            if progress:
                sys.stderr.write("\n")
            cases[key] = {
                "n": len(sufs), "ik_rejections": rejected, "infeasible_redrawn": n_infeasible,
                "suf_exact_N": _stats(sufs),
                "time_ms": {m: _stats(v) for m, v in times.items() if v},
                "relative_suf": {m: _stats(v) for m, v in rel.items() if v},
            }
            rel_for_fig[key] = rel
    fig = None
    if out_dir is not None:
        fig = str(_boxplot(rel_for_fig, Path(out_dir)))
    return {"table": _table(cases), "cases": cases, "figure": fig,
            "n_configs": n_configs, "seed": seed, "n_directions": n_directions}


def _table(cases: dict[str, Any]) -> str:
    cols = [*METHODS, "pycapacity", "build"]
    lines = ["time per call [ms], median (IQR)"]
    lines.append(f"{'case':<26}" + "".join(f"{c:>19}" for c in cols))
    for key, c in cases.items():
        row = f"{key:<26}"
        for m in cols:
            t = c["time_ms"].get(m)
            row += f"{'-':>19}" if t is None else f"{t['median']:>10.3f} ({t['iqr']:6.3f})"
        lines.append(row)
    lines.append("")
    lines.append("SUF relative to exact, median [min, max]; exact SUF median [N]")
    lines.append(f"{'case':<26}" + "".join(f"{c:>22}" for c in [*METHODS[1:], "pycapacity"])
                 + f"{'exact N':>10}")
    for key, c in cases.items():
        row = f"{key:<26}"
        for m in [*METHODS[1:], "pycapacity"]:
            r = c["relative_suf"].get(m)
            row += f"{'-':>22}" if r is None else (
                f"{r['median']:>8.4f} [{r['min']:.3f},{r['max']:.3f}]")
        row += f"{c['suf_exact_N']['median']:>10.2f}"
        lines.append(row)
    return "\n".join(lines)


def _boxplot(rel: dict[str, dict[str, list[float]]], out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    keys = [k for k in rel if k.startswith("manipulation")]
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 4), sharey=True)
    axes = np.atleast_1d(axes)
    names = ["fibonacci", "affine", "quadratic", "single", "pycapacity"]
    for ax, k in zip(axes, keys, strict=True):
        ax.axhspan(0.0, 1.0, color="#e8f5e9", zorder=0)
        ax.axhspan(1.0, 10.0, color="#ffebee", zorder=0)
        data = [rel[k][n] for n in names if rel[k].get(n)]
        ax.boxplot(data, tick_labels=[n for n in names if rel[k].get(n)])
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_title(k)
        top = max(max(max(v) for v in rel[kk].values() if v) for kk in keys)
        ax.set_ylim(0.7, max(1.5, top * 1.05))
        ax.set_ylabel("SUF / exact SUF")
    fig.suptitle("Fig. 4: relative SUF (green: conservative, red: over-estimate)")
    fig.tight_layout()
    path = out_dir / "suf_fig4_boxplot.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
