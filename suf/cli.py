"""Command line: ``python -m suf compute|bench|design``.

Exit codes: 0 success, 2 bad input (the message names the field), 1 anything else.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from suf.blas import limit_blas_threads
from suf.case import load_case
from suf.errors import SufInputError
from suf.methods import METHODS, make_solver


def _compute(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    prob = case.problem()
    direction = np.array(args.direction, dtype=float) if args.direction else None
    if direction is not None and not np.linalg.norm(direction) > 0:
        raise SufInputError("--direction: must be a non-zero vector")
    solver = (make_solver(args.method, args.n_directions, direction)
              if direction is not None else make_solver(args.method, args.n_directions))
    res = solver.solve(prob)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        d = ", ".join(f"{x:+.4f}" for x in res.direction)
        print(f"{res.method}: SUF = {res.suf_N:.3f} N, worst direction [{d}], "
              f"status {res.status}, {res.time_ms:.3f} ms")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from suf.bench import run_bench

    report = run_bench(n_configs=args.n_configs, seed=args.seed, out_dir=Path(args.out),
                       n_directions=args.n_directions, progress=not args.json)
    print(report["table"])
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "table"}))
    return 0


def _design(args: argparse.Namespace) -> int:
    from suf.design import run_design

    report = run_design(out_dir=Path(args.out), quick=args.quick, progress=True,
                        rrd=not args.no_rrd)
    print(report["summary"])
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "summary"}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (sub-commands compute, bench, design)."""
    p = argparse.ArgumentParser(prog="python -m suf", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compute", help="SUF of one case file")
    c.add_argument("--case", required=True, help="case file (JSON, see suf.case)")
    c.add_argument("--method", choices=METHODS, default="exact")
    c.add_argument("--n-directions", type=int, default=1024, help="fibonacci directions")
    c.add_argument("--direction", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="single: force direction, world (default straight down 0 0 -1)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=_compute)
    b = sub.add_parser("bench", help="Table I and Fig. 4 on seeded random configurations")
    b.add_argument("--n-configs", type=int, default=30, help="per scenario and prong setting")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--n-directions", type=int, default=1024)
    b.add_argument("--out", default="docs/figures", help="folder for suf_fig4_boxplot.png")
    b.add_argument("--json", action="store_true", help="figures as JSON on the last line")
    b.set_defaults(func=_bench)
    d = sub.add_parser("design", help="Eq. 6 prong design, Figs. 3 and 5")
    d.add_argument("--out", default="docs/figures", help="folder for the PNGs and the .rrd")
    d.add_argument("--quick", action="store_true", help="coarser grids (for tests)")
    d.add_argument("--no-rrd", action="store_true", help="skip the Rerun recording")
    d.add_argument("--json", action="store_true", help="results as JSON on the last line")
    d.set_defaults(func=_design)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (OpenBLAS limited to one thread, see suf.blas)."""
    args = build_parser().parse_args(argv)
    limit_blas_threads(1)
    try:
        return int(args.func(args))
    except SufInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
