"""Demo robot process: the synthetic trial at the control rate, published on Zenoh.

``python -m tools.telemetry.demo --listen tcp/127.0.0.1:7447 --duration 10`` stands in for
the control loop until ``deploy/run_robot`` exists: a fixed-rate loop (absolute deadlines)
builds a :class:`~tools.telemetry.snapshot.SyntheticTelemetry` snapshot per tick and enqueues
it; the publisher thread does the rest. It prints the publisher's counters as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any


def run_loop(publisher: Any, generator: Any, rate_hz: float, n_ticks: int,
             stop: threading.Event | None = None) -> dict[str, float]:
    """Enqueue ``n_ticks`` snapshots at ``rate_hz`` on absolute deadlines; returns timing.

    Returns:
        ``deadline_misses`` (ticks that started after their deadline plus one period),
        ``enqueue_p99_us`` and ``enqueue_max_us`` of the enqueue call.
    """
    period = 1.0 / rate_hz
    costs = []
    misses = 0
    start = time.perf_counter()
    for k in range(n_ticks):
        if stop is not None and stop.is_set():
            break
        deadline = start + k * period
        now = time.perf_counter()
        if now < deadline:
            time.sleep(deadline - now)
        elif now - deadline > period:
            misses += 1
        snap = generator.snapshot(k)
        t0 = time.perf_counter()
        publisher.enqueue(snap, copy=False)
        costs.append(time.perf_counter() - t0)
    costs.sort()
    n = len(costs)
    return {"ticks": float(n), "deadline_misses": float(misses),
            "enqueue_p99_us": 1e6 * costs[min(n - 1, int(0.99 * n))] if n else 0.0,
            "enqueue_max_us": 1e6 * costs[-1] if n else 0.0}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the demo publisher."""
    import zenoh

    from hal.description import load_description
    from tools.telemetry.publisher import PublisherConfig, TelemetryPublisher
    from tools.telemetry.snapshot import SyntheticTelemetry
    from tools.telemetry.zenoh_config import load_config

    p = argparse.ArgumentParser(prog="python -m tools.telemetry.demo", description=__doc__)
    p.add_argument("--robot", default="anymal_b")
    p.add_argument("--config", default=None, help="Zenoh JSON5 (default deploy/zenoh/sim.json5)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--rate-hz", type=float, default=400.0)
    p.add_argument("--duration", type=float, default=10.0, help="[s]")
    p.add_argument("--wait-subscriber", type=float, default=0.0,
                   help="wait up to this many s for a subscriber before starting")
    args = p.parse_args(argv)
    desc = load_description(args.robot)
    gen = SyntheticTelemetry(desc, rate_hz=args.rate_hz)
    conf = load_config(args.config, listen=args.listen)
    with zenoh.open(conf) as session:
        pub = TelemetryPublisher(session, args.robot,
                                 PublisherConfig(dims=(7 + desc.n_joints, 6 + desc.n_joints,
                                                       desc.n_joints)))
        pub.start()
        if args.wait_subscriber > 0:
            wait_for_subscriber(session, args.robot, args.wait_subscriber)
        try:
            timing = run_loop(pub, gen, args.rate_hz, int(args.duration * args.rate_hz))
        finally:
            pub.stop()
        stats = pub.stats()
    print(json.dumps({"timing": timing, "publisher": stats.__dict__}, sort_keys=True))
    return 0


def wait_for_subscriber(session: Any, robot: str, timeout_s: float) -> bool:
    """Wait until a subscriber matches ``prong/<robot>/telemetry/state`` (or the timeout)."""
    from tools.telemetry.schema import topic_key

    probe = session.declare_publisher(topic_key(robot, "state"))
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if probe.matching_status.matching:
                return True
            time.sleep(0.02)
        return False
    finally:
        probe.undeclare()


if __name__ == "__main__":
    sys.exit(main())
