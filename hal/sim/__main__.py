"""``python -m hal.sim``: run the simulated actuator bank as its own process.

Examples::

    # across processes inside a private network namespace (see hal.netns):
    ip netns exec NS python -m hal.sim --interface udp_multicast --mode lockstep
    # on a Linux box with vcan0..vcan4:
    python -m hal.sim --interface socketcan --channel-prefix v --mode realtime

Exit codes: 0 done (duration reached or SIGINT/SIGTERM), 2 bad arguments or configuration,
3 the buses could not be opened.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import tomllib
from pathlib import Path
from typing import Any

from hal.description import RobotDescription, load_description
from hal.errors import BusError, DescriptionError
from hal.sim.bank import BankConfig, PushProfile, SimBank
from hal.sim.faults import FaultConfig
from hal.sim.imu import ImuNoiseConfig
from hal.sim.model import BoxSpec, SceneConfig
from hal.transport import INTERFACES, TransportConfig, close_buses, open_buses

log = logging.getLogger("hal.sim")

_SCENARIO_KEYS = {"push", "box", "obstacle", "floor_friction", "imu", "faults"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(prog="python -m hal.sim", description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="anymal_b", help="description name or TOML path")
    p.add_argument("--interface", choices=INTERFACES, default="udp_multicast")
    p.add_argument("--channel-prefix", default="")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--rate", type=float, default=400.0, help="control rate [Hz]")
    p.add_argument("--physics-dt", type=float, default=0.0005, help="physics step [s]")
    p.add_argument("--duration", type=float, default=None, help="sim time to run [s]")
    p.add_argument("--lockstep-timeout", type=float, default=0.5, help="[s]")
    p.add_argument("--scenario", type=Path, default=None,
                   help="TOML with [push], [box], [obstacle], [imu], [faults]")
    p.add_argument("--start", choices=("stand", "prongs"), default="stand",
                   help="initial pose: standing, or resting on the prongs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--summary", type=Path, default=None, help="write a JSON summary here")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop (as on SIGTERM) when the process that started the bank dies")
    p.add_argument("--ready-file", type=Path, default=None,
                   help="touch this file once the buses are open")
    p.add_argument("-v", "--verbose", action="store_true")
    return p.parse_args(argv)


def load_scenario(path: Path | None) -> dict[str, Any]:
    """Read a scenario file; unknown tables are an error naming them."""
    if path is None:
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"scenario {path}: {exc}") from exc
    unknown = sorted(set(data) - _SCENARIO_KEYS)
    if unknown:
        raise ValueError(f"scenario {path}: unknown key {unknown[0]!r} "
                         f"(allowed: {', '.join(sorted(_SCENARIO_KEYS))})")
    return data


def _box(tbl: dict[str, Any], where: str) -> BoxSpec:
    allowed = {"size_m", "position_m", "mass_kg"}
    bad = sorted(set(tbl) - allowed)
    if bad:
        raise ValueError(f"{where}.{bad[0]}: unknown key (allowed: {sorted(allowed)})")
    return BoxSpec(tuple(tbl["size_m"]), tuple(tbl["position_m"]),
                   float(tbl.get("mass_kg", 1.0)))


def bank_config_from(args: argparse.Namespace, scenario: dict[str, Any],
                     initial: tuple[float, tuple[float, ...]] | None,
                     desc: RobotDescription) -> BankConfig:
    """Build the bank configuration from arguments and a scenario."""
    push = None
    if "push" in scenario:
        allowed = {"force_N", "start_s", "ramp_s", "hold_s", "point_base_m"}
        bad = sorted(set(scenario["push"]) - allowed)
        if bad:
            raise ValueError(f"push.{bad[0]}: unknown key (allowed: {sorted(allowed)})")
        pt = dict(scenario["push"])
        for k in ("force_N", "point_base_m"):
            if k in pt:
                pt[k] = tuple(float(x) for x in pt[k])
        push = PushProfile(**pt)
    scene = None
    if any(k in scenario for k in ("box", "obstacle", "floor_friction")):
        scene = SceneConfig(
            box=_box(scenario["box"], "box") if "box" in scenario else None,
            obstacle=_box(scenario["obstacle"], "obstacle") if "obstacle" in scenario else None,
            floor_friction=scenario.get("floor_friction"))
    imu = ImuNoiseConfig.from_mapping(scenario["imu"]) if "imu" in scenario else ImuNoiseConfig()
    faults = (FaultConfig.from_mapping(scenario["faults"], joint_names=desc.joint_names,
                                       bus_names=[b.name for b in desc.can.buses])
              if "faults" in scenario else None)
    return BankConfig(
        faults=faults,
        mode=args.mode, control_rate_hz=args.rate, physics_dt_s=args.physics_dt,
        lockstep_timeout_s=args.lockstep_timeout, push=push, scene=scene, imu_noise=imu,
        seed=args.seed,
        initial_base_height_m=None if initial is None else initial[0],
        initial_q_joints_rad=None if initial is None else initial[1])


def main(argv: list[str] | None = None) -> int:
    """Run the bank until the duration is reached or a signal arrives."""
    args = parse_args(argv)
    if args.exit_with_parent:
        from hal.proc import die_with_parent

        die_with_parent(signal.SIGTERM)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        desc = load_description(args.robot)
        scenario = load_scenario(args.scenario)
        initial = None
        if args.start == "prongs":
            from wbc.model import build_model

            q = build_model(desc).q_on_prongs()
            initial = (float(q[2]) + 0.002, tuple(float(x) for x in q[7:]))
        cfg = bank_config_from(args, scenario, initial, desc)
    except (DescriptionError, ValueError, KeyError, TypeError) as exc:
        print(f"hal.sim: configuration error: {exc}", file=sys.stderr)
        return 2
    try:
        buses = open_buses(desc, TransportConfig(args.interface, args.channel_prefix,
                                                 fd=desc.can.fd))
    except BusError as exc:
        print(f"hal.sim: {exc}", file=sys.stderr)
        return 3
    try:
        bank = SimBank(desc, buses, cfg)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: bank.stop_event.set())
        if args.ready_file is not None:
            args.ready_file.write_text("ready\n")
        log.info("sim bank up: %s, %s mode, %.0f Hz, %d physics steps per period",
                 args.interface, args.mode, args.rate, cfg.substeps)
        bank.run(duration_s=args.duration)
        summary = bank.summary()
        if args.summary is not None:
            args.summary.write_text(json.dumps(summary, indent=2))
        log.info("sim bank done at t = %.3f s", bank.t_s)
    finally:
        close_buses(buses)
    return 0


if __name__ == "__main__":
    sys.exit(main())
