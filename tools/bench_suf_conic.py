"""Time the affine and quadratic SUF per conic backend on the bench configurations.

Same sampling as ``python -m suf bench`` (seed, configurations redrawn while exact is not
optimal). Prints median (IQR) per case, method and backend [ms, wall-clock per solve call,
matrices given], the largest relative difference of the SUF to Clarabel's and the Clarabel
fallbacks per backend (``nb``, ``ipm``);
``--json`` puts the figures on the last line.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from suf.blas import limit_blas_threads
from suf.exact import ExactSolver
from suf.models import load_model
from suf.problem import ProblemBuilder, SufProblem
from suf.robust import BACKENDS, AffineSolver, QuadraticSolver
from suf.scenarios import sample_configurations
from tools.bench_common import loadavg, percentile, write_json_line

CASES = (("teleoperation", False), ("teleoperation", True), ("manipulation", False),
         ("manipulation", True))


def _problems(scenario: str, prongs: bool, n: int, seed: int) -> list[SufProblem]:
    it = sample_configurations(scenario, prongs, seed)
    builders: dict[tuple[Any, ...], ProblemBuilder] = {}
    out: list[SufProblem] = []
    ex = ExactSolver()
    while len(out) < n:
        s, _ = next(it)
        key = (s.urdf, s.end_effector, tuple(c.label() for c in s.contacts))
        if key not in builders:
            builders[key] = ProblemBuilder(load_model(s.urdf), s.contacts, s.end_effector, 0.7)
        prob = builders[key].build(s.q)
        if ex.solve(prob).status == "optimal":
            out.append(prob)
    return out


def run(n: int, seed: int) -> dict[str, Any]:
    """{case: {method: {backend: {median, iqr, fallbacks}, "max_rel_diff": {backend: float}}}}."""
    res: dict[str, Any] = {}
    for scenario, prongs in CASES:
        key = f"{scenario}{' + prongs' if prongs else ''}"
        probs = _problems(scenario, prongs, n, seed)
        res[key] = {}
        for cls in (AffineSolver, QuadraticSolver):
            per: dict[str, Any] = {}
            sufs: dict[str, np.ndarray] = {}
            for backend in BACKENDS:
                solver = cls(backend=backend)
                solver.solve(probs[0])  # build the per-size solver once
                out = [solver.solve(p) for p in probs]
                t = np.array([r.time_ms for r in out])
                q1, med, q3 = (float(percentile(t, q) or 0.0) for q in (25, 50, 75))
                per[backend] = {"median": med, "iqr": q3 - q1,
                                "fallbacks": int(sum(r.info.get("fallbacks", 0)
                                                     for r in out))}
                sufs[backend] = np.array([r.suf_N for r in out])
            ref = np.maximum(np.abs(sufs["clarabel"]), 1e-12)
            per["max_rel_diff"] = {b: float(np.max(np.abs(sufs[b] - sufs["clarabel"]) / ref))
                                   for b in BACKENDS if b != "clarabel"}
            res[key][cls.method] = per
    return res


def main(n: int, seed: int, as_json: bool) -> None:
    """Run and print the table (and JSON)."""
    limit_blas_threads(1)
    res = run(n, seed)
    print(f"load average: {loadavg()[0]:.2f}; {n} configurations per case, seed {seed}")
    others = [b for b in BACKENDS if b != "clarabel"]
    print(f"{'case':<26}{'method':<11}" + "".join(f"{b + ' [ms]':>22}" for b in BACKENDS)
          + "".join(f"{'rel diff ' + b:>15}" for b in others) + "  fallbacks")
    for key, per_case in res.items():
        for method, per in per_case.items():
            cells = "".join(f"{per[b]['median']:>11.3f} ({per[b]['iqr']:6.3f})  "
                            for b in BACKENDS)
            diffs = "".join(f"{per['max_rel_diff'][b]:>15.1e}" for b in others)
            fb = " ".join(str(per[b]["fallbacks"]) for b in others)
            print(f"{key:<26}{method:<11}{cells}{diffs}  {fb}")
    if as_json:
        write_json_line(res)


def cli(argv: list[str] | None = None) -> int:
    """Parse the arguments, run, print; returns the exit code (2: a bad value)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="configurations per case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="figures as JSON on the last line")
    a = ap.parse_args(argv)
    if a.n < 1:
        ap.error(f"--n {a.n}: at least 1 configuration")
    main(a.n, a.seed, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
