"""The viewer process: Zenoh subscriber -> Rerun (spawned viewer, web viewer, or .rrd file).

``main(argv)`` parses arguments and calls :func:`run`. The process prepares a private Rerun
state directory with analytics disabled before importing :mod:`rerun`, opens a Zenoh session
(no scouting; ``--connect`` endpoints, by default the robot's default listen endpoint
tcp/127.0.0.1:7447), and loops: poll the ring channel, log to Rerun. It ends on
SIGINT/SIGTERM, after ``--duration`` seconds, or with ``--until-final`` when the publisher's
final ``meta`` message arrives; it then prints its counters as one JSON line.

``--spawn`` needs a display for the native viewer's window. Without one ($DISPLAY,
$WAYLAND_DISPLAY and $WAYLAND_SOCKET unset) it records to out/viewer.rrd instead and says so:
the native viewer would fail to open its window while the SDK kept waiting for it.

Exit codes (docs/exit_codes.md): 0 done, 1 a failure while running (Rerun could not be set up,
the web viewer's port did not open), 2 bad arguments, configuration, description or output
path, 5 no answer (the Zenoh session to the robot could not be opened). Every code other than
0 comes with one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from deploy.telemetry.schema import META_TOPIC
from deploy.telemetry.zenoh_config import (
    DEFAULT_ROBOT_ENDPOINT,
    ZenohConfigError,
    endpoints,
    load_client_config,
)
from hal.description import load_description
from hal.errors import DescriptionError
from hal.exit_codes import EXIT_NO_ANSWER, EXIT_OK, EXIT_RUNTIME_FAULT, EXIT_USAGE
from hal.help_format import DefaultsHelpFormatter
from tools.viewer.receiver import TelemetryReceiver
from tools.viewer.rerun_env import prepare_rerun_environment, rerun_cli

log = logging.getLogger("tools.viewer")

HEADLESS_SPAWN_RRD = Path("out/viewer.rrd")
"""Where ``--spawn`` records instead when there is no display (relative to the working
directory)."""
DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")
"""Environment variables of which the native viewer needs one to open a window."""


class ViewerError(Exception):
    """An expected failure of the viewer: the message for stderr and the exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    """Command-line arguments of the viewer (``--help`` shows every default)."""
    p = argparse.ArgumentParser(prog="python -m tools.viewer", description=__doc__,
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--robot", default="anymal_b", help="robot name in the key expressions")
    p.add_argument("--description", default=None,
                   help="robot description (deploy/robots/<name>.toml); default: --robot")
    p.add_argument("--config", default=None, help="Zenoh JSON5 file (default: deploy/zenoh/"
                   "sim.json5; production: deploy/zenoh/operator.json5)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint of the robot, repeatable (default: the --config "
                   f"file's connect endpoints, or {DEFAULT_ROBOT_ENDPOINT}, the robot's "
                   "default listen endpoint, when it has none)")
    p.add_argument("--mode", default="client", choices=("peer", "client"),
                   help="Zenoh session mode")
    p.add_argument("--user", default=None,
                   help="Zenoh usrpwd username (default: none, no usrpwd)")
    p.add_argument("--password-file", default=None,
                   help="file holding the password of --user (default: none)")
    sink = p.add_mutually_exclusive_group(required=True)
    sink.add_argument("--rrd", default=None, help="write the recording to this .rrd file")
    sink.add_argument("--spawn", action="store_true",
                      help="spawn a native Rerun viewer; without a display ($DISPLAY, "
                      f"$WAYLAND_DISPLAY unset) record to {HEADLESS_SPAWN_RRD} instead")
    sink.add_argument("--serve-web", action="store_true",
                      help="serve the web viewer on 127.0.0.1 (see --web-port)")
    p.add_argument("--web-port", type=int, default=9090,
                   help="web viewer HTTP port (--serve-web)")
    p.add_argument("--grpc-port", type=int, default=9876, help="Rerun gRPC port (--serve-web)")
    p.add_argument("--model-rate-hz", type=float, default=50.0,
                   help="rate of the 3-D robot, contacts and trajectory [Hz]")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many s (default: run until SIGINT/SIGTERM, or the "
                   "final meta with --until-final)")
    p.add_argument("--until-final", action="store_true",
                   help="stop when the publisher's final meta message arrives")
    p.add_argument("--idle-timeout", type=float, default=None,
                   help="with --until-final: also stop after this many s without data "
                   "(default: no idle limit)")
    p.add_argument("--rerun-state-dir", default=None,
                   help="private Rerun config/data dir (default: a temporary directory)")
    p.add_argument("--ring", type=int, default=8192, help="subscriber ring length [samples]")
    return p


def display_available(env: Mapping[str, str] | None = None) -> bool:
    """Whether a native window can be opened: one of :data:`DISPLAY_VARIABLES` is set."""
    e = os.environ if env is None else env
    return any(e.get(k) for k in DISPLAY_VARIABLES)


def check_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse values argparse cannot catch by type (exit 2 through ``p.error``)."""
    for name in ("duration", "idle_timeout", "model_rate_hz"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            p.error(f"--{name.replace('_', '-')} {value}: must be > 0")
    if args.ring < 1:
        p.error(f"--ring {args.ring}: must be >= 1")
    for name in ("web_port", "grpc_port"):
        port = getattr(args, name)
        if not 1 <= port <= 65535:
            p.error(f"--{name.replace('_', '-')} {port}: not a TCP port (1..65535)")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (docs/exit_codes.md)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_args(parser, args)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    if args.spawn and not display_available():
        rrd = HEADLESS_SPAWN_RRD
        log.warning("no display ($%s unset): --spawn cannot open the native viewer's "
                    "window; recording to %s instead. Open it with `rerun %s` where there is "
                    "a display, or choose --rrd PATH or --serve-web.",
                    ", $".join(DISPLAY_VARIABLES), rrd.resolve(), rrd)
        rrd.parent.mkdir(parents=True, exist_ok=True)
        args.spawn, args.rrd = False, str(rrd)
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_signal)
        signal.signal(signal.SIGTERM, _on_signal)
    try:
        with tempfile.TemporaryDirectory(prefix="prong-rerun-") as tmp:
            state_dir = Path(args.rerun_state_dir or tmp)
            try:
                prepare_rerun_environment(state_dir)
            except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                raise ViewerError(f"cannot set up Rerun with analytics off in {state_dir}: "
                                  f"{exc}", EXIT_RUNTIME_FAULT) from exc
            summary = run(args, stop)
    except ViewerError as exc:
        print(f"viewer: {exc}", file=sys.stderr)
        return exc.code
    if args.rrd:
        summary["rrd"] = str(args.rrd)
    print(json.dumps(summary, sort_keys=True))
    return EXIT_OK


def run(args: argparse.Namespace, stop: threading.Event) -> dict[str, Any]:
    """Subscribe and log until ``stop`` is set or a stop condition holds; returns counters."""
    # Imported only here, after main() has prepared Rerun's private state directory with
    # analytics off: prepare_rerun_environment must run before rerun is imported.
    import rerun as rr

    from tools.viewer.rerun_log import RerunTelemetryLogger, blueprint

    password = None
    try:
        if args.password_file:
            password = Path(args.password_file).read_text().strip()
    except OSError as exc:
        raise ViewerError(f"--password-file: {exc}", EXIT_USAGE) from exc
    try:
        conf = load_client_config(args.config, mode=args.mode, connect=args.connect,
                                  user=args.user, password=password)
    except ZenohConfigError as exc:
        raise ViewerError(f"configuration: {exc}", EXIT_USAGE) from exc
    try:
        desc = load_description(args.description or args.robot)
    except DescriptionError as exc:
        raise ViewerError(str(exc), EXIT_USAGE) from exc
    if args.rrd:
        try:
            Path(args.rrd).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ViewerError(f"--rrd {args.rrd}: cannot make its folder: {exc}",
                              EXIT_USAGE) from exc
    rec = rr.RecordingStream(f"prong_{args.robot}")
    children: list[subprocess.Popen[bytes]] = []
    bp = blueprint()
    if args.rrd:
        rec.save(args.rrd, default_blueprint=bp)
    elif args.spawn:
        rec.spawn(default_blueprint=bp)
    else:
        # The CLI binds where we say (127.0.0.1); the SDK's serve_grpc would bind 0.0.0.0.
        web = subprocess.Popen([rerun_cli(), "--serve-web", "--bind", "127.0.0.1",
                                "--port", str(args.grpc_port), "--web-viewer-port",
                                str(args.web_port), "--hide-welcome-screen"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)
        children.append(web)
        log.warning("web viewer on http://127.0.0.1:%d: the page itself (not this process) "
                    "asks tel.rerun.io (usage statistics, no off switch), fonts.googleapis.com, "
                    "api.github.com and app.rerun.io; block them in the browser, e.g. chromium "
                    "--host-resolver-rules='MAP * ~NOTFOUND, EXCLUDE 127.0.0.1' (docs/"
                    "telemetry.md)", args.web_port)
        try:
            _wait_port("127.0.0.1", args.grpc_port, timeout_s=30.0)
        except TimeoutError as exc:
            os.killpg(web.pid, signal.SIGKILL)
            web.wait(timeout=10)
            raise ViewerError(str(exc), EXIT_RUNTIME_FAULT) from exc
        rec.connect_grpc(f"rerun+http://127.0.0.1:{args.grpc_port}/proxy",
                         default_blueprint=bp)
    logger = RerunTelemetryLogger(rec, desc, model_rate_hz=args.model_rate_hz)
    logger.log_static()
    t0 = time.monotonic()
    try:
        summary = _loop(args, stop, conf, logger, t0)
    finally:
        rec.flush()
        rec.disconnect()
        for child in children:
            os.killpg(child.pid, signal.SIGTERM)
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
                child.wait(timeout=10)
    return summary


def _loop(args: argparse.Namespace, stop: threading.Event, conf: Any, logger: Any,
          t0: float) -> dict[str, Any]:
    last_data = t0
    final = False
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = str(exc).split("  at ")[0]  # without the Rust source location
        where = ", ".join(endpoints(conf, "connect"))
        raise ViewerError(f"cannot open a Zenoh session to {where}: {reason} (robot running "
                          "with --telemetry?)", EXIT_NO_ANSWER) from exc
    with session:
        receiver = TelemetryReceiver(session, args.robot, capacity=args.ring)
        log.info("viewer subscribed to prong/%s/telemetry/** via %s", args.robot,
                 ", ".join(endpoints(conf, "connect")))
        try:
            while not stop.is_set():
                msgs = receiver.poll(timeout_s=0.05)
                now = time.monotonic()
                if msgs:
                    last_data = now
                    logger.log_many(msgs, receiver.tracker)
                    final = final or any(m.topic == META_TOPIC and m.fields.get("final")
                                         for m in msgs)
                if args.until_final and final:
                    break
                if args.duration is not None and now - t0 >= args.duration:
                    break
                if (args.until_final and args.idle_timeout is not None
                        and now - last_data >= args.idle_timeout):
                    log.warning("no telemetry for %.1f s: stopping", args.idle_timeout)
                    break
        finally:
            receiver.close()
    summary = receiver.tracker.summary()
    summary["logged"] = dict(logger.logged)
    summary["final_received"] = final
    return summary


def _wait_port(host: str, port: int, timeout_s: float) -> None:
    """Wait until a TCP port accepts connections, or raise TimeoutError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"rerun --serve-web did not open {host}:{port} within {timeout_s} s "
                       "(is the port taken?)")


if __name__ == "__main__":
    sys.exit(main())
