"""Command line: ``python -m suf compute|bench|design``.

``compute`` prints the SUF of one case file. ``bench`` (the paper's Table I and Fig. 4) and
``design`` (Eq. 6, Figs. 3 and 5) write their figures into ``--out`` (default ``out/suf``, under
the current directory) and print where each file went; ``--out docs/figures`` is the explicit
way to update the figures committed with the documentation. The affine and quadratic methods
run compiled code (numba): the first run on a machine compiles it (15-100 s, announced on
stderr) and keeps it in numba's on-disk cache, later runs load it in ≈ 0.2 s.

Exit codes (docs/exit_codes.md): 0 success, 1 runtime fault (a solver failed), 2 usage or
configuration error (bad arguments or case file: the message names the field; an output
folder that cannot be made).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hal.exit_codes import EXIT_OK, EXIT_RUNTIME_FAULT, EXIT_USAGE
from hal.help_format import DefaultsHelpFormatter
from suf.blas import limit_blas_threads
from suf.case import load_case
from suf.errors import SolverError, SufInputError
from suf.methods import METHODS, make_solver

#: Default folder of the figures of ``bench`` and ``design`` (relative to the current directory).
DEFAULT_OUT = Path("out") / "suf"


def _announce(line: str) -> None:
    """A progress line on stderr (stdout keeps the results, ``--json`` its last line)."""
    print(line, file=sys.stderr, flush=True)


def _compile_conic(what: str) -> None:
    """Compile or load the conic solvers' code, saying so on stderr when it compiles."""
    from suf.robust import ensure_compiled

    ensure_compiled(what, announce=_announce)


def _out_dir(path: Path) -> Path:
    """The output folder, created; an impossible one is a usage error naming ``--out``."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SufInputError(f"--out: cannot create the folder {path}: {exc}") from exc
    return path


def _wrote(paths: Sequence[str | None]) -> None:
    for p in paths:
        if p is not None:
            print(f"wrote {p}")


def _compute(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    prob = case.problem()
    direction = np.array(args.direction, dtype=float) if args.direction else None
    if direction is not None and not np.linalg.norm(direction) > 0:
        raise SufInputError("--direction: must be a non-zero vector")
    if args.method == "affine":
        _compile_conic("affine SOCP solver")
    elif args.method == "quadratic":
        _compile_conic("quadratic SDP solver")
    solver = (make_solver(args.method, args.n_directions, direction)
              if direction is not None else make_solver(args.method, args.n_directions))
    res = solver.solve(prob)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        d = ", ".join(f"{x:+.4f}" for x in res.direction)
        print(f"{res.method}: SUF = {res.suf_N:.3f} N, worst direction [{d}], "
              f"status {res.status}, {res.time_ms:.3f} ms")
    return EXIT_OK


def _bench(args: argparse.Namespace) -> int:
    from suf.bench import run_bench

    out = _out_dir(Path(args.out))
    _compile_conic("affine SOCP and quadratic SDP solvers")
    report = run_bench(n_configs=args.n_configs, seed=args.seed, out_dir=out,
                       n_directions=args.n_directions, progress=not args.json)
    print(report["table"])
    _wrote([report["figure"]])
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "table"}))
    return EXIT_OK


def _design(args: argparse.Namespace) -> int:
    from suf.design import run_design

    out = _out_dir(Path(args.out))
    _compile_conic("affine SOCP solver")
    report = run_design(out_dir=out, quick=args.quick, progress=True, rrd=not args.no_rrd)
    print(report["summary"])
    _wrote(report["figures"])
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "summary"}))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (sub-commands compute, bench, design; defaults in ``--help``)."""
    fmt = DefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="python -m suf", description=__doc__, formatter_class=fmt)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compute", help="SUF of one case file", formatter_class=fmt,
                       description="SUF of one case file (schema: suf.case).")
    c.add_argument("--case", required=True, help="case file (JSON, see suf.case)")
    c.add_argument("--method", choices=METHODS, default="exact", help="SUF method")
    c.add_argument("--n-directions", type=int, default=1024, help="fibonacci directions")
    c.add_argument("--direction", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="single: force direction, world; without it straight down (0 0 -1)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=_compute)
    b = sub.add_parser("bench", help="Table I and Fig. 4 on seeded random configurations",
                       formatter_class=fmt,
                       description="Table I and Fig. 4: time and accuracy of every method.")
    b.add_argument("--n-configs", type=int, default=30, help="per scenario and prong setting")
    b.add_argument("--seed", type=int, default=0, help="seed of the configuration sampler")
    b.add_argument("--n-directions", type=int, default=1024, help="fibonacci directions")
    b.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="folder for suf_fig4_boxplot.png (docs/figures updates the committed "
                        "figure)")
    b.add_argument("--json", action="store_true", help="figures as JSON on the last line")
    b.set_defaults(func=_bench)
    d = sub.add_parser("design", help="Eq. 6 prong design, Figs. 3 and 5", formatter_class=fmt,
                       description="Eq. 6 prong design study, Figs. 3 and 5.")
    d.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="folder for the PNGs and the .rrd (docs/figures updates the committed "
                        "figures)")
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
        return EXIT_USAGE
    except SolverError as exc:
        print(f"runtime fault: {exc}", file=sys.stderr)
        return EXIT_RUNTIME_FAULT
