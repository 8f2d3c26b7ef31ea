"""Benchmark SufMonitor's torso-push SUF per tick, cold vs warm-started (exact method).

Run ``.venv/bin/python tools/bench_suf_monitor.py`` (a table) or ``... --json`` (the same
figures as one JSON object on the last line).

Set-up: ANYmal B (``load_description("anymal_b")``, ``wbc.model.build_model``, 40 N·m legs,
the description's friction), push on the base (``SufMonitor`` default), static. Cases: around
``rm.q_on_prongs()`` on 4 feet and on 4 feet + 2 prongs, and around standing
(``rm.stand_at_height(rm.standing_height_m())``, foot spheres on the floor) on 4 feet (the
prongs are 13 cm above the floor there, so they are not a stance). Each case runs
``--ticks`` consecutive ticks at ``--rate-hz`` of small joint motion: joint ``j`` at
``q0_j + amp·sin(2π f_j t + φ_j)`` with seeded ``f_j ∈ [0.3, 1] Hz`` and phases, base fixed.

Every tick is computed by two monitors on the same ``q``: ``warm_start=False`` (cold: each
tick from the six axis directions) and the default (warm: from the previous tick's final hull
directions and DAQP active sets, :mod:`suf.exact`); their order alternates per tick. Figures:
time per tick [ms] (``SufResult.time_ms``: matrices built + solve, wall ``perf_counter``) as
median / p95 / max, LPs per tick (mean, max), the share of warm-started ticks and the largest
relative difference of the two SUFs. The machine is shared: the load average is printed
before and after.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from tools.bench_common import loadavg, percentile, write_json_line

FEET = ("LF_FOOT", "LH_FOOT", "RF_FOOT", "RH_FOOT")
PRONGS = ("FRONT_PRONG", "HIND_PRONG")


def _stats(ms: list[float], lps: list[int]) -> dict[str, float | None]:
    a = np.asarray(ms)
    n = np.asarray(lps)
    return {"median_ms": percentile(a, 50), "p95_ms": percentile(a, 95),
            "max_ms": float(a.max()), "lps_mean": float(n.mean()), "lps_max": int(n.max())}


def run_case(rm: Any, q0: np.ndarray, contacts: Sequence[str], ticks: int, rate_hz: float,
             amp: float, seed: int) -> dict[str, Any]:
    """Cold and warm monitors over ``ticks`` ticks of joint motion around ``q0``."""
    from suf.monitor import SufMonitor

    rng = np.random.default_rng(seed)
    nj = q0.size - 7
    freq = rng.uniform(0.3, 1.0, nj)
    phase = rng.uniform(0.0, 2 * np.pi, nj)
    cold = SufMonitor(rm, warm_start=False)
    warm = SufMonitor(rm)
    # One untimed tick each: the builder and solver of the contact set are created on first use.
    cold.compute(q0, contacts)
    warm.compute(q0, contacts)
    out: dict[str, tuple[list[float], list[int]]] = {"cold": ([], []), "warm": ([], [])}
    worst_rel = 0.0
    n_warm = 0
    suf = []
    for k in range(ticks):
        t = k / rate_hz
        q = q0.copy()
        q[7:] += amp * np.sin(2 * np.pi * freq * t + phase)
        order = (("cold", cold), ("warm", warm)) if k % 2 == 0 else (("warm", warm),
                                                                    ("cold", cold))
        res = {}
        for name, mon in order:
            r = mon.compute(q, contacts)
            res[name] = r
            out[name][0].append(r.time_ms)
            out[name][1].append(r.lp_count)
        n_warm += bool(res["warm"].info.get("warm", False))
        c, w = res["cold"].suf_N, res["warm"].suf_N
        worst_rel = max(worst_rel, abs(w - c) / max(abs(c), 1e-12))
        suf.append(c)
    figs: dict[str, Any] = {name: _stats(*v) for name, v in out.items()}
    figs["speedup_median"] = figs["cold"]["median_ms"] / figs["warm"]["median_ms"]
    figs["warm_ticks"] = n_warm
    figs["ticks"] = ticks
    figs["max_rel_suf_diff"] = worst_rel
    figs["suf_N_range"] = [float(min(suf)), float(max(suf))]
    figs["contacts"] = list(contacts)
    return figs


def run_benchmark(args: argparse.Namespace) -> dict[str, Any]:
    """All cases; returns the figures."""
    from hal.description import load_description
    from wbc.model import build_model

    rm = build_model(load_description("anymal_b"))
    stand = rm.stand_at_height(rm.standing_height_m())
    cases = {
        "on prongs, 4 feet": (rm.q_on_prongs(), FEET),
        "on prongs, 4 feet + 2 prongs": (rm.q_on_prongs(), FEET + PRONGS),
        "standing, 4 feet": (stand, FEET),
    }
    load_before = loadavg()
    results = {name: run_case(rm, q0, cs, args.ticks, args.rate_hz, args.amp, args.seed)
               for name, (q0, cs) in cases.items()}
    return {"bench": "suf_monitor", "robot": "anymal_b", "ticks": args.ticks,
            "rate_hz": args.rate_hz, "amp_rad": args.amp, "seed": args.seed,
            "python": platform.python_version(), "cpus": os.cpu_count(),
            "loadavg_before": load_before, "loadavg_after": loadavg(), "cases": results}


def _print_table(r: dict[str, Any]) -> None:
    print(f"SufMonitor torso push, ANYmal B, {r['ticks']} ticks at {r['rate_hz']:g} Hz, joint "
          f"motion ±{r['amp_rad']:g} rad; load average before {r['loadavg_before']}, after "
          f"{r['loadavg_after']}")
    head = (f"{'case':30s} {'':5s} {'median':>7s} {'p95':>7s} {'max':>7s} {'LPs':>6s} "
            f"{'LPs max':>7s}")
    print(head)
    for name, c in r["cases"].items():
        for mode in ("cold", "warm"):
            s = c[mode]
            print(f"{name if mode == 'cold' else '':30s} {mode:5s} {s['median_ms']:7.3f} "
                  f"{s['p95_ms']:7.3f} {s['max_ms']:7.3f} {s['lps_mean']:6.1f} "
                  f"{s['lps_max']:7d}")
        print(f"{'':30s} speed-up {c['speedup_median']:.2f}x (median), warm ticks "
              f"{c['warm_ticks']}/{c['ticks']}, SUF {c['suf_N_range'][0]:.2f}.."
              f"{c['suf_N_range'][1]:.2f} N, max |warm − cold|/cold {c['max_rel_suf_diff']:.1e}")
    print("times [ms]: matrices + solve per tick (SufResult.time_ms)")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command line."""
    p = argparse.ArgumentParser(prog="tools/bench_suf_monitor.py",
                                description=(__doc__ or "").split("\n")[0])
    p.add_argument("--ticks", type=int, default=200, help="ticks per case (default 200)")
    p.add_argument("--rate-hz", type=float, default=20.0,
                   help="tick rate of the joint motion [Hz] (default 20, the supervisor's)")
    p.add_argument("--amp", type=float, default=0.02,
                   help="joint motion amplitude [rad] (default 0.02)")
    p.add_argument("--seed", type=int, default=0, help="seed of frequencies and phases")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = p.parse_args(argv)
    if args.ticks < 2:
        p.error("--ticks: at least 2")
    if not (args.rate_hz > 0 and np.isfinite(args.rate_hz)):
        p.error("--rate-hz: must be > 0")
    if not (args.amp >= 0 and np.isfinite(args.amp)):
        p.error("--amp: must be >= 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; print a table, or the figures as JSON on the last line."""
    args = parse_args(argv)
    r = run_benchmark(args)
    if args.json:
        write_json_line(r)
    else:
        _print_table(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
