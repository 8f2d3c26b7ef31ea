"""Record the synthetic trial into an .rrd through the real path (RobotLink -> Zenoh -> viewer).

``python -m tools.viewer.demo_recording OUT.rrd --seconds 4.5`` opens a
:class:`~deploy.telemetry.robot_link.RobotLink` on a free loopback port with a viewer child
writing ``OUT.rrd``, publishes ``seconds`` of :class:`~tools.synthetic_telemetry.SyntheticTelemetry`
at a multiple of real time (``--speed``), stops the link (the viewer finishes the file) and
prints the link's counters as one JSON line. 4.5 s ends in FREE_FRONT_LEGS, the front feet
up, the weight on the hind feet and the prongs (docs/figures/viewer.png is a real run).
Exit codes (docs/exit_codes.md): 0 recorded, 1 the viewer failed, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hal.exit_codes import EXIT_OK, EXIT_RUNTIME_FAULT
from tools.bench_common import check_out_dir, check_robot


def record(rrd: Path, seconds: float = 4.5, *, robot: str = "anymal_b", rate_hz: float = 400.0,
           speed: float = 2.0) -> dict[str, Any]:
    """Publish ``seconds`` [s, controller time] of the synthetic trial and record it to ``rrd``.

    Args:
        rrd: Output recording.
        seconds: Controller time to publish [s].
        robot: Robot description name.
        rate_hz: Control rate of the synthetic trial [Hz].
        speed: Publish this many times faster than real time (the queue holds 256 snapshots).

    Returns:
        :meth:`RobotLink.stats` after stop.
    """
    from deploy.telemetry.robot_link import RobotLink
    from deploy.telemetry.zenoh_config import free_tcp_port, tcp_endpoint
    from hal.description import load_description
    from tools.synthetic_telemetry import SyntheticTelemetry

    desc = load_description(robot)
    gen = SyntheticTelemetry(desc, rate_hz=rate_hz)
    link = RobotLink(robot, None, [tcp_endpoint(free_tcp_port())], None, rrd,
                     description=desc)
    try:
        link.start()
        period = 1.0 / (rate_hz * speed)
        t0 = time.monotonic()
        for k in range(round(seconds * rate_hz)):
            link.publish(gen.snapshot(k))
            delay = t0 + (k + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        stats = link.stop()
    return stats


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="python -m tools.viewer.demo_recording",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rrd", type=Path)
    p.add_argument("--seconds", type=float, default=4.5, help="controller time [s]")
    p.add_argument("--robot", default="anymal_b")
    p.add_argument("--speed", type=float, default=2.0, help="times real time")
    a = p.parse_args(argv)
    if not (a.seconds > 0 and a.speed > 0):
        p.error("--seconds and --speed must be > 0")
    check_robot(p, a.robot)
    check_out_dir(p, a.rrd.parent, "rrd")
    stats = record(a.rrd, a.seconds, robot=a.robot, speed=a.speed)
    print(json.dumps(stats, sort_keys=True, default=str))
    viewer = stats.get("viewer") or {}
    if viewer.get("exit_code") != 0:
        print(f"demo_recording: the viewer exited with code {viewer.get('exit_code')}",
              file=sys.stderr)
        return EXIT_RUNTIME_FAULT
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
