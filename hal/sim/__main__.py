"""``python -m hal.sim``: run the simulated actuator bank as its own process.

The bank answers the robot's CAN protocol; a controller on the same buses drives it. Which
interface reaches it:

* ``virtual`` (default): python-can's in-process buses. Only a controller in this same process
  can send on them, so a bank started alone waits (and says so once a second); use it to check
  that the bank comes up, or from code (``hal.sim.inprocess``, ``deploy/run_robot --sim``).
* ``udp_multicast``: across processes, only inside a private network namespace (``hal.netns``;
  ``deploy/run_robot --sim --interface udp_multicast`` makes one). Refused outside one.
* ``socketcan``: kernel CAN interfaces (``--channel-prefix v`` for vcan0..vcan4).

Examples::

    ip netns exec NS python -m hal.sim --interface udp_multicast --mode lockstep
    python -m hal.sim --interface socketcan --channel-prefix v --mode realtime
    python -m hal.sim --initial-pose '{"base_height_m": 0.36, "q_joints_rad": [...12 values]}'

``--initial-pose`` is a JSON object ``{"base_height_m": float, "q_joints_rad": [n floats]}``:
the base height above the floor [m] and the joint positions [rad] in the description's joint
order (pinocchio's: LF, LH, RF, RH; HAA, HFE, KFE). The controller side computes poses such as
"resting on the prongs" (``wbc.model``) and passes them; the bank itself knows only the
description's standing pose (the default).

MuJoCo's log file (``MUJOCO_LOG.TXT``) goes to ``--mujoco-log-dir``, else the folder of
``--summary``, else a private temporary folder; never the current directory.

Exit codes (docs/exit_codes.md): 0 done (duration reached or SIGINT/SIGTERM), 1 runtime fault
(the bank failed while running), 2 usage or configuration error (arguments, description,
scenario, initial pose, udp_multicast outside a network namespace), 3 hardware not available
(the CAN interfaces could not be opened), 4 the simulator did not come up (the MuJoCo model or
the bank could not be built).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from hal.config_reader import ConfigReader
from hal.description import RobotDescription, load_description
from hal.errors import BusError, DescriptionError, SimConfigError
from hal.exit_codes import (
    EXIT_NO_HARDWARE,
    EXIT_OK,
    EXIT_RUNTIME_FAULT,
    EXIT_SIM_DOWN,
    EXIT_USAGE,
)
from hal.help_format import DefaultsHelpFormatter
from hal.sim.bank import BankConfig, PushProfile, SimBank
from hal.sim.faults import FaultConfig
from hal.sim.imu import ImuNoiseConfig
from hal.sim.model import BoxSpec, SceneConfig, direct_mujoco_log
from hal.transport import (
    INTERFACES,
    TransportConfig,
    channel_for,
    close_buses,
    in_private_network_namespace,
    open_buses,
)

log = logging.getLogger("hal.sim")

_SCENARIO_KEYS = {"push", "box", "obstacle", "floor_friction", "imu", "faults"}
_POSE_KEYS = {"base_height_m", "q_joints_rad"}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (every option's default appears in ``--help``)."""
    p = argparse.ArgumentParser(prog="python -m hal.sim", description=__doc__,
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--robot", default="anymal_b", help="description name or TOML path")
    p.add_argument("--interface", choices=INTERFACES, default="virtual",
                   help="CAN interface: virtual = in-process (a controller in this process "
                        "only), udp_multicast = across processes inside a network namespace, "
                        "socketcan = kernel interfaces")
    p.add_argument("--channel-prefix", default="",
                   help="prepended to each bus name (socketcan 'v': vcan0...; virtual: "
                        "a private set of channels); by default none")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: the physics advances when every actuator got its command; "
                        "realtime: on the wall clock from the first command on")
    p.add_argument("--rate", type=float, default=400.0, help="control rate [Hz]")
    p.add_argument("--physics-dt", type=float, default=0.0005, help="physics step [s]")
    p.add_argument("--duration", type=float, default=None,
                   help="sim time to run [s]; without it the bank runs until SIGINT/SIGTERM")
    p.add_argument("--lockstep-timeout", type=float, default=2.0,
                   help="lockstep: advance anyway after this long without a full command "
                        "set, once commands have started [s]")
    p.add_argument("--scenario", type=Path, default=None,
                   help="TOML with [push], [box], [obstacle], floor_friction, [imu], "
                        "[faults]; without it: flat floor, no push, no faults, IMU noise "
                        "defaults")
    p.add_argument("--initial-pose", default=None, metavar="JSON",
                   help='initial pose {"base_height_m": m, "q_joints_rad": [rad, ...]} in the '
                        "description's joint order; without it the description's "
                        "standing pose, feet 2 mm above the floor")
    p.add_argument("--seed", type=int, default=0, help="seed of every random generator")
    p.add_argument("--summary", type=Path, default=None,
                   help="write a JSON summary here when the bank stops; without it none")
    p.add_argument("--mujoco-log-dir", type=Path, default=None,
                   help="folder for MuJoCo's MUJOCO_LOG.TXT; without it the folder of "
                        "--summary, else <tmp>/prong-mujoco-<uid>")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop (as on SIGTERM) when the process that started the bank dies")
    p.add_argument("--ready-file", type=Path, default=None,
                   help="write this file once the buses are open; without it none")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="log at DEBUG (without it: INFO)")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (usage errors exit with code 2)."""
    return build_parser().parse_args(argv)


def load_scenario(path: Path | None) -> dict[str, Any]:
    """Read a scenario file; unknown tables are an error naming them.

    Raises:
        SimConfigError: unreadable file, invalid TOML or an unknown top-level key.
    """
    if path is None:
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SimConfigError(f"scenario {path}: {exc}") from exc
    ConfigReader(SimConfigError, prefix=f"scenario {path}: ").check_keys(data, "",
                                                                         _SCENARIO_KEYS)
    return data


def parse_initial_pose(text: str, desc: RobotDescription) -> tuple[float, tuple[float, ...]]:
    """The ``--initial-pose`` JSON: base height [m] and joint positions [rad].

    Args:
        text: ``{"base_height_m": float, "q_joints_rad": [n floats]}``, joints in the
            description's order (``desc.joint_names``).
        desc: The robot description (number of joints and their limits).

    Raises:
        SimConfigError: not JSON, not an object, unknown or missing keys, wrong types or
            lengths, a height outside (0, 2] m, a joint outside its limits; the message starts
            with ``--initial-pose:`` and names the key (and the joint).
    """
    r = ConfigReader(SimConfigError, prefix="--initial-pose: ")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SimConfigError(f"--initial-pose: not valid JSON ({exc}); expected "
                             '{"base_height_m": float, "q_joints_rad": '
                             f"[{desc.n_joints} floats]}}") from None
    r.check_keys(data, "", _POSE_KEYS, _POSE_KEYS)
    height = r.number(data, "base_height_m", "", "m", positive=True, hi=2.0)
    q = r.vector(data, "q_joints_rad", "", desc.n_joints, "rad")
    for i, (name, lim) in enumerate(zip(desc.joint_names, desc.limits, strict=True)):
        if not lim.q_min_rad <= q[i] <= lim.q_max_rad:
            raise r.fail(f"q_joints_rad[{i}]",
                         f"{name} = {q[i]} rad is outside its limits "
                         f"[{lim.q_min_rad}, {lim.q_max_rad}] rad (joint order: "
                         f"{', '.join(desc.joint_names)})")
    return height, tuple(float(x) for x in q)


def _box(r: ConfigReader, tbl: Any, where: str) -> BoxSpec:
    t = r.check_keys(tbl, where, {"size_m", "position_m", "mass_kg"}, {"size_m", "position_m"})
    size = r.vector(t, "size_m", where, 3, "m")
    if not all(x > 0.0 for x in size):
        raise r.fail(f"{where}.size_m", f"edge lengths must be > 0 m, got {size.tolist()}")
    pos = r.vector(t, "position_m", where, 3, "m")
    mass = r.number(t, "mass_kg", where, "kg", positive=True) if "mass_kg" in t else 1.0
    return BoxSpec((float(size[0]), float(size[1]), float(size[2])),
                   (float(pos[0]), float(pos[1]), float(pos[2])), mass)


def _push(r: ConfigReader, tbl: Any) -> PushProfile:
    t = r.check_keys(tbl, "push", {"force_N", "start_s", "ramp_s", "hold_s", "point_base_m"})
    kw: dict[str, Any] = {}
    for k, unit in (("force_N", "N"), ("point_base_m", "m")):
        if k in t:
            v = r.vector(t, k, "push", 3, unit)
            kw[k] = (float(v[0]), float(v[1]), float(v[2]))
    for k in ("start_s", "ramp_s", "hold_s"):
        if k in t:
            kw[k] = r.number(t, k, "push", "s", lo=0.0)
    return PushProfile(**kw)


def bank_config_from(scenario: Mapping[str, Any],
                     initial: tuple[float, tuple[float, ...]] | None,
                     desc: RobotDescription, *, mode: Literal["lockstep", "realtime"] = "lockstep",
                     rate_hz: float = 400.0,
                     physics_dt_s: float = 0.0005, lockstep_timeout_s: float = 2.0,
                     seed: int = 0) -> BankConfig:
    """Build the bank configuration from a scenario and the bank's timing.

    Args:
        scenario: The scenario tables (:func:`load_scenario`).
        initial: Base height [m] and joint positions [rad] at start, or ``None`` (standing).
        desc: The robot description.
        mode: ``lockstep`` or ``realtime``.
        rate_hz: Control rate [Hz].
        physics_dt_s: Physics step [s].
        lockstep_timeout_s: Lockstep: longest wait for a period's commands [s].
        seed: Seed of the noise and fault draws.

    Raises:
        SimConfigError, ValueError: a bad scenario value (the message names the key).
    """
    r = ConfigReader(SimConfigError, prefix="scenario: ")
    push = _push(r, scenario["push"]) if "push" in scenario else None
    scene = None
    if any(k in scenario for k in ("box", "obstacle", "floor_friction")):
        scene = SceneConfig(
            box=_box(r, scenario["box"], "box") if "box" in scenario else None,
            obstacle=(_box(r, scenario["obstacle"], "obstacle") if "obstacle" in scenario
                      else None),
            floor_friction=(r.number(scenario, "floor_friction", "", "", positive=True,
                                     hi=5.0) if "floor_friction" in scenario else None))
    imu = ImuNoiseConfig.from_mapping(scenario["imu"]) if "imu" in scenario else ImuNoiseConfig()
    faults = (FaultConfig.from_mapping(scenario["faults"], joint_names=desc.joint_names,
                                       bus_names=[b.name for b in desc.can.buses])
              if "faults" in scenario else None)
    return BankConfig(
        faults=faults,
        mode=mode, control_rate_hz=rate_hz, physics_dt_s=physics_dt_s,
        lockstep_timeout_s=lockstep_timeout_s, push=push, scene=scene, imu_noise=imu,
        seed=seed,
        initial_base_height_m=None if initial is None else initial[0],
        initial_q_joints_rad=None if initial is None else initial[1])


def bus_label(desc: RobotDescription, tcfg: TransportConfig) -> tuple[str, str | None]:
    """How the bank's log names its buses (interface and channels), and who can reach them."""
    channels = ", ".join(channel_for(tcfg, b.name, i) for i, b in enumerate(desc.can.buses))
    if tcfg.interface == "virtual":
        return (f"virtual channels {channels}",
                "virtual buses are in-process: only a controller in this same process can "
                "send on them (from another process: --interface udp_multicast inside a "
                "network namespace, or socketcan)")
    if tcfg.interface == "udp_multicast":
        return f"udp_multicast groups {channels} (ports from {tcfg.udp_port})", None
    return f"socketcan interfaces {channels}", None


def main(argv: list[str] | None = None) -> int:
    """Run the bank until the duration is reached or a signal arrives; the exit code."""
    args = parse_args(argv)
    if args.exit_with_parent:
        from hal.proc import die_with_parent

        die_with_parent(signal.SIGTERM)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        desc = load_description(args.robot)
        scenario = load_scenario(args.scenario)
        initial = (None if args.initial_pose is None
                   else parse_initial_pose(args.initial_pose, desc))
        cfg = bank_config_from(scenario, initial, desc, mode=args.mode, rate_hz=args.rate,
                               physics_dt_s=args.physics_dt,
                               lockstep_timeout_s=args.lockstep_timeout, seed=args.seed)
    except (DescriptionError, ValueError) as exc:
        print(f"hal.sim: configuration error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.interface == "udp_multicast" and not in_private_network_namespace():
        print("hal.sim: --interface udp_multicast needs a private network namespace (from "
              "the root namespace its multicast would leave the machine): run it under "
              "`ip netns exec NAME python -m hal.sim ...` with a namespace made as in hal.netns "
              "(root), or let `deploy/run_robot --sim --interface udp_multicast` make one; "
              "--interface virtual serves a controller in the same process", file=sys.stderr)
        return EXIT_USAGE
    log_dir = args.mujoco_log_dir or (args.summary.resolve().parent if args.summary else None)
    log.info("MuJoCo log: %s", direct_mujoco_log(log_dir))
    tcfg = TransportConfig(args.interface, args.channel_prefix, fd=desc.can.fd)
    try:
        buses = open_buses(desc, tcfg)
    except BusError as exc:
        print(f"hal.sim: {exc}", file=sys.stderr)
        return EXIT_NO_HARDWARE
    try:
        try:
            label, hint = bus_label(desc, tcfg)
            bank = SimBank(desc, buses, cfg, bus_label=label, wait_hint=hint)
        except Exception as exc:  # MuJoCo could not build the model or the initial state
            log.debug("the sim bank did not come up", exc_info=True)
            print(f"hal.sim: the simulator did not come up: {exc}", file=sys.stderr)
            return EXIT_SIM_DOWN
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: bank.stop_event.set())
        if args.ready_file is not None:
            args.ready_file.write_text("ready\n")
        log.info("sim bank up: %s, %s mode, %.0f Hz, %d physics steps per period",
                 args.interface, args.mode, args.rate, cfg.substeps)
        rc = EXIT_OK
        try:
            bank.run(duration_s=args.duration)
        except Exception:  # a fault while running: still write what happened
            log.exception("the sim bank failed at t = %.3f s", bank.t_s)
            rc = EXIT_RUNTIME_FAULT
        if args.summary is not None:
            args.summary.write_text(json.dumps(bank.summary(), indent=2))
        log.info("sim bank done at t = %.3f s", bank.t_s)
    finally:
        close_buses(buses)
    return rc


if __name__ == "__main__":
    sys.exit(main())
