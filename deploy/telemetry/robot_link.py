"""The robot process's link to the outside: telemetry process (Zenoh), commands, viewer child.

The robot runtime (``deploy/runtime.py``, run by ``deploy/run_robot.py``) owns one
:class:`RobotLink`::

    link = RobotLink("anymal_b", None, [DEFAULT_ROBOT_ENDPOINT], handler, Path("trial.rrd"),
                     description=desc)
    link.start()                       # telemetry process, viewer child
    try:
        loop = ControlLoop(..., after_tick=lambda tick, t, timer: link.publish(
            snapshot_from_loop(...)))
        loop.run(...)
    finally:
        link.stop()                    # final meta, the viewer finishes the .rrd, session closed

(``DEFAULT_ROBOT_ENDPOINT`` from :mod:`deploy.telemetry.zenoh_config`: where the viewer and the
operator CLI connect by default.)

:meth:`RobotLink.publish` is the only call of the control loop: it queues the snapshot for the
packing thread, which writes it into a shared-memory ring read by the telemetry process
(:mod:`deploy.telemetry.link_process`). That process owns the Zenoh session, the publisher and
the command queryable, so that no encoding and no Zenoh thread ever holds the loop's
interpreter lock.

:func:`snapshot_from_loop` builds a :class:`~deploy.telemetry.schema.TelemetrySnapshot` from the
controller's own data with fresh float64 copies (so the snapshot can be handed over without
another copy), and :func:`can_counters_from` / :func:`stage_times_from` flatten the driver's
counters and the loop's stage timer.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from deploy.telemetry.command_server import CommandHandler
from deploy.telemetry.link_process import LinkProcess, LinkProcessError
from deploy.telemetry.packing import RingSizes
from deploy.telemetry.publisher import PublisherConfig
from deploy.telemetry.schema import SEVERITIES, Rfp, SafetyEvent, TelemetrySnapshot, topic_key
from deploy.telemetry.zenoh_config import endpoints, load_config
from hal.description import RobotDescription, load_description

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
CONTACT_THRESHOLD_N = 5.0
"""Default normal-force threshold [N] above which a contact counts as closed."""


class RobotLinkError(RuntimeError):
    """The link could not start (the message names the part: session, viewer...)."""


class RobotLink:
    """The telemetry process (session, publisher, command server) and the viewer child.

    Args:
        robot: Robot name in the key expressions (``prong/<robot>/...``), a plain name.
        zenoh_config_path: Zenoh JSON5 of the robot process (default ``deploy/zenoh/sim.json5``).
        listen: Listen endpoints (replace the file's when non-empty), e.g.
            ``[DEFAULT_ROBOT_ENDPOINT]`` (``tcp/127.0.0.1:7447``, where the viewer and the
            operator CLI connect by default); empty: the file's.
        command_handler: ``handler(command, args, operator) -> (accepted, reason)``, thread-safe
            (it runs on the link's command thread); ``None``: no command queryable.
        rrd_path: Write a Rerun recording here with a viewer child process
            (``python -m tools.viewer --rrd``); ``None``: no viewer.
        description: The robot description (for the snapshot check ``(nq, nv, n_joints)`` and
            the viewer's model); default: loaded by ``robot``'s name when a viewer or the
            check needs it.
        description_name: Name or TOML path the viewer loads (default ``robot``).
        viewer_config_path: Zenoh JSON5 of the viewer (default ``deploy/zenoh/sim.json5``,
            client mode); with TLS/ACL configs also ``viewer_user`` and
            ``viewer_password_file``.
        viewer_user: Username of the viewer (usrpwd).
        viewer_password_file: File holding its password.
        publisher_config: Queue length, topic policies, the packing thread's priority
            (``dims`` is filled in if unset).
        viewer_start_timeout_s: Longest wait for the viewer to subscribe [s].
        viewer_stop_timeout_s: Longest wait for the viewer to finish the file [s].
        viewer_log_dir: Where the viewer's stdout/stderr and the telemetry process's stderr
            go (default: a temporary directory, kept until :meth:`stop`).
        python: Interpreter of the viewer child (default: this one).
        viewer_idle: Run the viewer child under SCHED_IDLE (``chrt --idle``) so it only uses
            CPU time the robot process does not want.
        viewer_nice: Niceness added to the viewer child (``nice -n``; 0: none). The viewer is
            not real-time; on a small machine it must not take CPU from the control loop
            (tools/bench_telemetry.py measures the loop's overruns with it attached).
        ring_sizes: Slots of the shared-memory rings to the telemetry process (default
            :class:`~deploy.telemetry.packing.RingSizes`).
    """

    def __init__(self, robot: str, zenoh_config_path: Path | None, listen: Sequence[str],
                 command_handler: CommandHandler | None = None, rrd_path: Path | None = None,
                 *, description: RobotDescription | None = None,
                 description_name: str | None = None,
                 viewer_config_path: Path | None = None, viewer_user: str | None = None,
                 viewer_password_file: Path | None = None,
                 publisher_config: PublisherConfig | None = None,
                 viewer_start_timeout_s: float = 90.0, viewer_stop_timeout_s: float = 60.0,
                 viewer_log_dir: Path | None = None, python: str | None = None,
                 viewer_nice: int = 10, viewer_idle: bool = True,
                 ring_sizes: RingSizes | None = None) -> None:
        topic_key(robot, "state")  # validates the name
        self.ring_sizes = ring_sizes
        self.robot = robot
        self.zenoh_config_path = zenoh_config_path
        self.listen = list(listen)
        self.command_handler = command_handler
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        self.description = description
        self.description_name = description_name or robot
        self.viewer_config_path = viewer_config_path
        self.viewer_user = viewer_user
        self.viewer_password_file = viewer_password_file
        self.publisher_config = publisher_config
        self.viewer_start_timeout_s = viewer_start_timeout_s
        self.viewer_stop_timeout_s = viewer_stop_timeout_s
        self.viewer_log_dir = viewer_log_dir
        self.python = python or sys.executable
        if not 0 <= viewer_nice <= 19:
            raise ValueError(f"viewer_nice: expected 0..19, got {viewer_nice}")
        self.viewer_nice = viewer_nice
        self.viewer_idle = viewer_idle
        self.viewer: subprocess.Popen[bytes] | None = None
        self.link_process: LinkProcess | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._viewer_out: Path | None = None
        self._viewer_err: Path | None = None
        self._viewer_summary: dict[str, Any] | None = None
        self._viewer_exit: int | None = None
        self._viewer_killed = False
        self._not_running = 0
        self._started = False
        self._stopped = False

    # ------------------------------------------------------------------ lifetime

    def start(self) -> None:
        """Start the telemetry process (session, publisher, command server), then the viewer.

        Raises:
            RobotLinkError: the telemetry process cannot open its session (e.g. a taken
                port: the message has the child's reason), or the viewer exits or does not
                subscribe within ``viewer_start_timeout_s`` (everything started is stopped).
            ZenohConfigError: a bad configuration file or endpoint.
        """
        if self._started:
            raise RobotLinkError("RobotLink: already started")
        self._started = True
        try:
            cfg = self.publisher_config or PublisherConfig()
            if cfg.dims is None:
                desc = self._desc()
                n = int(desc.n_joints)
                cfg = dataclasses.replace(cfg, dims=(7 + n, 6 + n, n))
            self.link_process = LinkProcess(
                self.robot, self.zenoh_config_path, self.listen, cfg, self.command_handler,
                ring_sizes=self.ring_sizes, log_dir=self._log_dir(), python=self.python)
            try:
                self.link_process.start()
            except LinkProcessError as exc:
                raise RobotLinkError(str(exc)) from exc
            if self.rrd_path is not None:
                self._start_viewer()
        except BaseException:
            self.stop()
            raise

    def _log_dir(self) -> Path:
        if self.viewer_log_dir is not None:
            d = Path(self.viewer_log_dir)
            d.mkdir(parents=True, exist_ok=True)
            return d
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="prong-link-")
        return Path(self._tmp.name)

    def stop(self) -> dict[str, Any]:
        """Stop everything (idempotent; never raises); returns :meth:`stats`.

        Order: the telemetry process stops its command queryable, drains the rings and
        publishes the final ``meta``; then the viewer (waits until it has written the
        recording and exited; SIGTERM, then SIGKILL of its process group after
        ``viewer_stop_timeout_s``); then the telemetry process closes its session and exits.
        """
        if self._stopped or not self._started:
            return self.stats()
        self._stopped = True
        if self.link_process is not None:
            try:
                self.link_process.stop_publishing()
            except Exception:
                log.exception("telemetry process stop")
        if self.viewer is not None:
            self._stop_viewer()  # it ends on the final meta (or its idle timeout)
        if self.link_process is not None:
            try:
                self.link_process.close()
            except Exception:
                log.exception("telemetry process close")
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return self.stats()

    def __enter__(self) -> RobotLink:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # ------------------------------------------------------------------ control loop

    def publish(self, snapshot: TelemetrySnapshot, *, copy: bool = False) -> None:
        """Hand this tick's snapshot over (a queue append; never blocks, never raises).

        Before :meth:`start` and after :meth:`stop` the snapshot is only counted
        (``published_while_not_running``).

        Args:
            snapshot: The tick's snapshot; ownership passes to the link (``copy=False``): do
                not mutate it afterwards (:func:`snapshot_from_loop` builds a fresh one).
            copy: Copy the arrays first (≈ 10 µs) when the caller reuses its buffers (the
                packing thread reads the snapshot up to a poll period later).
        """
        lp = self.link_process
        if self._stopped or lp is None:
            self._not_running += 1
            return
        lp.publish(snapshot.copy() if copy else snapshot)

    def wait_matching(self, timeout_s: float,
                      give_up: Callable[[], bool] | None = None) -> bool:
        """Wait until a subscriber matches the ``state`` topic (or the timeout [s]).

        ``give_up()`` is asked every 20 ms; True ends the wait (returns False).

        Raises:
            RobotLinkError: the link is not started or its telemetry process is gone.
        """
        lp = self.link_process
        if lp is None:
            raise RobotLinkError("RobotLink: not started")
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if lp.matching():
                    return True
            except LinkProcessError as exc:
                raise RobotLinkError(str(exc)) from exc
            if time.monotonic() > deadline or (give_up is not None and give_up()):
                return False
            time.sleep(0.02)

    # ------------------------------------------------------------------ report

    def stats(self) -> dict[str, Any]:
        """Counters: publisher, commands, viewer (pid, running, exit code, its summary).

        ``publisher``: the telemetry process's publisher counters with its ``ring`` losses,
        the packing side's ``writer`` and ``handover`` counters and ``running``;
        ``commands``: served / refused (with a command handler).
        """
        out: dict[str, Any] = {"robot": self.robot, "started": self._started,
                               "stopped": self._stopped,
                               "published_while_not_running": self._not_running}
        if self.link_process is not None:
            pub = self.link_process.stats()
            if "commands" in pub:
                out["commands"] = pub.pop("commands")
            out["publisher"] = pub
        if self.viewer is not None:
            out["viewer"] = {"pid": self.viewer.pid, "running": self.viewer.poll() is None,
                             "exit_code": self._viewer_exit, "killed": self._viewer_killed,
                             "rrd": str(self.rrd_path), "summary": self._viewer_summary}
        return out

    # ------------------------------------------------------------------ viewer child

    def _desc(self) -> RobotDescription:
        if self.description is None:
            self.description = load_description(self.description_name)
        return self.description

    def viewer_endpoint(self) -> str:
        """The endpoint the viewer connects to: the first listen endpoint, on loopback."""
        eps = list(self.listen) or endpoints(load_config(self.zenoh_config_path), "listen")
        if not eps:
            raise RobotLinkError("viewer: the robot listens nowhere (give listen endpoints)")
        ep = str(eps[0])
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", "::"):
            host = "127.0.0.1"
        if not port.isdigit() or port == "0":
            raise RobotLinkError(f"viewer: listen endpoint {ep!r} has no fixed port")
        return f"{proto}/{host}:{port}"

    def viewer_command(self) -> list[str]:
        """Command line of the viewer child."""
        assert self.rrd_path is not None
        cmd = [self.python, "-m", "tools.viewer", "--robot", self.robot,
               "--description", self.description_name, "--connect", self.viewer_endpoint(),
               "--rrd", str(self.rrd_path), "--until-final",
               "--idle-timeout", str(max(30.0, self.viewer_stop_timeout_s))]
        if self.viewer_config_path is not None:
            cmd += ["--config", str(self.viewer_config_path)]
        if self.viewer_user is not None:
            cmd += ["--user", self.viewer_user]
        if self.viewer_password_file is not None:
            cmd += ["--password-file", str(self.viewer_password_file)]
        return cmd

    def _start_viewer(self) -> None:
        assert self.rrd_path is not None
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        log_dir = self._log_dir()
        self._viewer_out, self._viewer_err = log_dir / "viewer.out", log_dir / "viewer.err"
        cmd = self.viewer_command()
        if self.viewer_nice:
            cmd = ["nice", "-n", str(self.viewer_nice), *cmd]
        if self.viewer_idle and shutil.which("chrt"):
            # SCHED_IDLE: the viewer only gets CPU time nobody else wants, so a recording on
            # the robot's own machine cannot delay the control loop
            cmd = ["chrt", "--idle", "0", *cmd]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH"))
                                            if p)
        with open(self._viewer_out, "wb") as out, open(self._viewer_err, "wb") as err:
            self.viewer = subprocess.Popen(cmd, cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                                           stdout=out, stderr=err, start_new_session=True)
        log.info("viewer pid %d -> %s", self.viewer.pid, self.rrd_path)
        viewer = self.viewer
        if self.wait_matching(self.viewer_start_timeout_s,
                              give_up=lambda: viewer.poll() is not None):
            return
        if viewer.poll() is not None:
            raise RobotLinkError(
                f"viewer exited with code {viewer.returncode} before it "
                f"subscribed: {self._viewer_stderr_tail()}")
        raise RobotLinkError(
            f"viewer did not subscribe within {self.viewer_start_timeout_s:.0f} s "
            f"({' '.join(cmd)}): {self._viewer_stderr_tail()}")

    def _viewer_stderr_tail(self, n: int = 2000) -> str:
        """The last ``n`` characters of the viewer's stderr."""
        try:
            return (self._viewer_err.read_text(errors="replace")[-n:]
                    if self._viewer_err else "")
        except OSError:
            return "(no log)"

    def _stop_viewer(self) -> None:
        v = self.viewer
        assert v is not None
        try:
            v.wait(timeout=self.viewer_stop_timeout_s)
        except subprocess.TimeoutExpired:
            log.error("viewer did not finish within %.0f s: stopping it",
                      self.viewer_stop_timeout_s)
            self._viewer_killed = True
            for sig, wait_s in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 10.0)):
                try:
                    os.killpg(v.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    v.wait(timeout=wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        self._viewer_exit = v.poll()
        try:  # the group leader is gone: nothing of its group may outlive it
            os.killpg(v.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if self._viewer_exit not in (0, None):
            log.error("viewer exited with code %s: %s", self._viewer_exit,
                      self._viewer_stderr_tail())
        try:
            text = self._viewer_out.read_text() if self._viewer_out else ""
            lines = [ln for ln in text.splitlines() if ln.startswith("{")]
            self._viewer_summary = json.loads(lines[-1]) if lines else None
        except (OSError, ValueError) as exc:
            log.warning("viewer summary unreadable: %s", exc)


# ---------------------------------------------------------------------- snapshot mapping


def _vec(name: str, x: npt.ArrayLike, n: int | None = None) -> npt.NDArray[np.float64]:
    a = np.array(x, dtype=np.float64)  # always a fresh copy
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise ValueError(f"{name}: expected a vector" + (f" of {n}" if n is not None else "")
                         + f", got shape {a.shape}")
    return a


def snapshot_from_loop(
    *, tick: int, time_s: float, phase: str, q: npt.ArrayLike, v: npt.ArrayLike,
    tau_cmd_Nm: npt.ArrayLike, tau_meas_Nm: npt.ArrayLike, temperature_C: npt.ArrayLike,
    contact_forces_N: Mapping[str, npt.ArrayLike] | None = None,
    contact_state: Mapping[str, bool] | None = None,
    contact_threshold_N: float = CONTACT_THRESHOLD_N,
    task_errors: Mapping[str, npt.ArrayLike] | None = None,
    stage_times_s: Mapping[str, float] | None = None, deadline_misses: int = 0,
    can_counters: Mapping[str, Any] | None = None,
    bus_load: Mapping[str, float] | None = None,
    suf_N: float | None = None, suf_age_s: float = math.inf,
    suf_direction: npt.ArrayLike | None = None,
    suf_thresholds_N: Mapping[str, float] | None = None,
    rfp: Rfp | tuple[npt.ArrayLike, npt.ArrayLike, int] | None = None,
    events: Iterable[SafetyEvent | tuple[str, str] | tuple[str, str, str]] = (),
) -> TelemetrySnapshot:
    """Build one tick's snapshot from the controller's data (fresh float64 copies).

    Field mapping (``run_robot`` with the WBC; names of the wbc/hal objects in brackets):

    - ``tick``, ``time_s``: the loop's tick and controller time [s] (``after_tick`` args).
    - ``phase``: phase name (``trial.phases.phase.value``).
    - ``q``, ``v``: pinocchio free-flyer configuration and velocity of the estimate
      (``trial.last_q``, ``trial.last_v``; base position world [m], quaternion x y z w,
      joints [rad]; v base-local [m/s, rad/s], joints [rad/s]).
    - ``tau_cmd_Nm``: commanded torques (``trial.last.tau_Nm``) [N·m];
      ``tau_meas_Nm``, ``temperature_C``: from the driver's ``JointState.tau`` and
      ``.temperature_C`` (pinocchio joint order).
    - ``contact_forces_N``: {foot or prong name: world force [N]} (``trial.last.forces_N``
      mapped to names); ``contact_state`` defaults to ``f_z > contact_threshold_N``.
    - ``task_errors``: {task: error vector} of the WBC levels.
    - ``stage_times_s``: :func:`stage_times_from` (``loop.timer``) [s].
    - ``deadline_misses``: ``loop.stats.overruns`` (cumulative).
    - ``can_counters``: :func:`can_counters_from` (``driver.counters.as_dict()``);
      ``bus_load``: ``driver.bus_load()`` (fraction of bit rate per bus).
    - ``suf_N``, ``suf_age_s``, ``suf_direction``, ``suf_thresholds_N``: the SUF worker's
      latest value [N], its age [s], worst direction (unit, world) and thresholds [N];
      ``None`` → NaN (no SUF yet).
    - ``rfp``: :class:`~deploy.telemetry.schema.Rfp` or ``(vertices_N, faces, revision)``;
      increase the revision when recomputed (published on change only).
    - ``events``: :class:`SafetyEvent` or ``(severity, text[, source])`` raised this tick.

    Raises:
        ValueError: a field has the wrong shape or an unknown severity (message names it).
    """
    q_a, v_a = _vec("q", q), _vec("v", v)
    tau_c = _vec("tau_cmd_Nm", tau_cmd_Nm)
    n = tau_c.shape[0]
    forces = {str(k): _vec(f"contact_forces_N[{k!r}]", f, 3)
              for k, f in (contact_forces_N or {}).items()}
    state = ({str(k): bool(s) for k, s in contact_state.items()} if contact_state is not None
             else {k: bool(f[2] > contact_threshold_N) for k, f in forces.items()})
    evs: list[SafetyEvent] = []
    for e in events:
        ev = e if isinstance(e, SafetyEvent) else SafetyEvent(*e)
        if ev.severity not in SEVERITIES:
            raise ValueError(f"events: severity {ev.severity!r} not in {SEVERITIES}")
        evs.append(ev)
    rfp_obj: Rfp | None
    if rfp is None or isinstance(rfp, Rfp):
        rfp_obj = rfp
    else:
        vtx, faces, rev = rfp
        rfp_obj = Rfp(np.array(vtx, dtype=np.float64).reshape(-1, 3),
                      np.array(faces, dtype=np.int32).reshape(-1, 3), int(rev))
    return TelemetrySnapshot(
        time_s=float(time_s), tick=int(tick), phase=str(phase), q=q_a, v=v_a, tau_cmd_Nm=tau_c,
        tau_meas_Nm=_vec("tau_meas_Nm", tau_meas_Nm, n),
        temperature_C=_vec("temperature_C", temperature_C, n),
        contact_forces_N=forces, contact_state=state,
        task_errors={str(k): _vec(f"task_errors[{k!r}]", np.ravel(e))
                     for k, e in (task_errors or {}).items()},
        stage_times_s={str(k): float(x) for k, x in (stage_times_s or {}).items()},
        deadline_misses=int(deadline_misses),
        can_counters=can_counters_from(can_counters or {}),
        bus_load={str(k): float(x) for k, x in (bus_load or {}).items()},
        suf_N=math.nan if suf_N is None else float(suf_N), suf_age_s=float(suf_age_s),
        suf_direction=(np.zeros(3) if suf_direction is None
                       else _vec("suf_direction", suf_direction, 3)),
        suf_thresholds_N={str(k): float(x) for k, x in (suf_thresholds_N or {}).items()},
        rfp=rfp_obj, events=evs,
    )


class CanCounts(dict[str, int]):
    """CAN counters as :func:`can_counters_from` returns them: flat, and never mutated.

    Snapshots may share one (run_robot's tap flattens every 10th tick and passes the same
    counts in between): :func:`can_counters_from` hands it back as it is.
    """


def can_counters_from(counters: Mapping[str, Any]) -> CanCounts:
    """Flatten CAN counters to {name: int}: ints kept, arrays and per-bus dicts summed.

    ``driver.counters.as_dict()`` gives e.g. ``bus_recoveries: {bus: n}``; the ``can``
    topic carries one integer per name (per-bus values become ``name/bus``). A
    :class:`CanCounts` is returned unchanged (flattening it again cost 2.6 µs per tick).
    """
    if type(counters) is CanCounts:
        return counters
    out = CanCounts()
    for name, val in counters.items():
        if type(val) is int:  # the common case first: the Mapping check below is an
            out[str(name)] = val  # ABC check, slow per tick
        elif isinstance(val, Mapping):
            for bus, x in val.items():
                out[f"{name}/{bus}"] = int(x)
        elif isinstance(val, np.ndarray):
            out[str(name)] = int(val.sum())
        elif isinstance(val, bool | int | np.integer):
            out[str(name)] = int(val)
        elif isinstance(val, float | np.floating) and math.isfinite(val):
            out[str(name)] = int(val)
    return out


def stage_times_from(timer: Any, stages: Iterable[str] | None = None) -> dict[str, float]:
    """Stage durations [s] of the last committed tick of a stage timer (``.last(stage)``).

    With ``wbc.loop.StageTimer`` inside ``after_tick`` this is the *previous* tick (the
    current one is committed after ``after_tick`` returns).
    """
    names = tuple(stages) if stages is not None else tuple(timer.stages)
    return {s: float(timer.last(s)) for s in names}


__all__ = [
    "CONTACT_THRESHOLD_N",
    "CanCounts",
    "RobotLink",
    "RobotLinkError",
    "can_counters_from",
    "snapshot_from_loop",
    "stage_times_from",
]
