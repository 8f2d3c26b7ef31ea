"""The telemetry process: Zenoh session, publisher and command queryable outside the robot process.

Why a process: every Python thread in the robot process shares the control loop's interpreter
lock. A publisher thread that encodes ~70 µs per snapshot, or a queryable polled at 200 Hz,
takes the lock each time the loop releases it (every CAN send and receive, every sleep), and
the loop waits behind it (docs/telemetry.md has the figures: with the publisher as a thread of
the robot process a viewer raised the loop's deadline misses clearly, with this process it
does not). Here the robot process keeps only:

- the loop thread's hand-over of each snapshot to a bounded queue (a ``deque.append``: no
  serialisation, no lock, no system call), and one thread that packs them into
  shared-memory ring slots (:class:`~deploy.telemetry.packing.HandoverThread`);
- one thread blocked in ``recv`` on a socketpair, which wakes only for an operator command or
  a reply to the link's own requests.

The child (``python -m deploy.telemetry.link_process``, started by :class:`LinkProcess`) opens
the robot's Zenoh session (the same JSON5 file and listen endpoints, so TLS, usrpwd and ACL
apply unchanged), reads the rings into a :class:`~deploy.telemetry.publisher.TelemetryPublisher`
and serves ``prong/<robot>/cmd/*`` with the :class:`~deploy.telemetry.command_server.CommandServer`
(parsing, rate limits, refusals). Each command is forwarded over the socketpair to the robot
process, whose handler (phase logic, supervisor) decides, and the answer goes back as the reply.

Control messages are msgpack maps on an ``AF_UNIX`` ``SOCK_SEQPACKET`` socketpair, one map
per datagram, with ``op``:

- child → robot: ``ready`` (pid), ``error`` (message; the child then exits),
  ``command`` (id, command, args, operator), ``reply`` (id, value), ``stopped`` (stats).
- robot → child: ``match`` / ``stats`` (id; answered by ``reply``), ``command_reply``
  (id, accepted, reason), ``stop`` (queryable off, rings drained, final ``meta``; answered
  by ``stopped``), ``close`` (session closed, the child exits).

Sends never block (a peer that stops reading makes them fail, never hang); the child's
reads time out every 0.5 s to notice SIGTERM.

The child ends when told to, on SIGTERM, or when the robot process's end of the socketpair
closes (the robot process died): it drains the rings, publishes the final ``meta`` and closes
its session. Exit codes (docs/exit_codes.md): 0 done, 1 the Zenoh session could not be opened
(e.g. the listen port is taken) or the process failed while running, 2 bad arguments or a bad
Zenoh configuration file.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict
from pathlib import Path
from queue import Queue
from typing import Any

import msgpack
import zenoh

from deploy.telemetry.command_server import CommandHandler, CommandServer
from deploy.telemetry.packing import (
    HandoverThread,
    Rings,
    RingSizes,
    SnapshotReader,
    SnapshotWriter,
)
from deploy.telemetry.publisher import PublisherConfig, TelemetryPublisher
from deploy.telemetry.schema import TelemetrySnapshot, TopicPolicy, topic_key
from deploy.telemetry.zenoh_config import ZenohConfigError, load_config, subscriber_matches
from hal.exit_codes import EXIT_OK, EXIT_RUNTIME_FAULT, EXIT_USAGE

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
MAX_DATAGRAM = 1 << 20


class LinkProcessError(RuntimeError):
    """The telemetry process could not start or does not answer (the message says which)."""


class Channel:
    """One end of the control socketpair: msgpack maps, one per datagram; sends are locked."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._lock = threading.Lock()

    def send(self, obj: Mapping[str, Any]) -> bool:
        """Send one message without ever blocking.

        Returns:
            False when the other end is gone or not reading (its receive buffer is full:
            a stuck peer must not hang the sender).
        """
        data = msgpack.packb(dict(obj), use_bin_type=True)
        try:
            with self._lock:
                self.sock.send(data, socket.MSG_DONTWAIT)
        except OSError:  # BlockingIOError included
            return False
        return True

    def recv(self, timeout_s: float | None = None) -> dict[str, Any] | None:
        """Receive one message; ``None`` on end of file (the other end closed).

        Raises:
            TimeoutError: nothing arrived within ``timeout_s`` [s].
        """
        try:
            if timeout_s is not None:
                ready, _, _ = select.select([self.sock], [], [], timeout_s)
                if not ready:
                    raise TimeoutError(f"no control message within {timeout_s} s")
            data = self.sock.recv(MAX_DATAGRAM)
        except TimeoutError:
            raise
        except (OSError, ValueError):  # closed (ValueError: select on a closed socket)
            return None
        if not data:
            return None
        obj = msgpack.unpackb(data, raw=False)
        if not isinstance(obj, dict) or "op" not in obj:
            raise ValueError(f"control message without op: {obj!r}"[:200])
        return obj

    def close(self) -> None:
        """Shut down (the peer sees end of file, a blocked ``recv`` returns) and close."""
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class _Pending:
    """Requests sent over a :class:`Channel` and waiting for their answer, by id."""

    def __init__(self) -> None:
        self._futures: dict[int, Future[Any]] = {}
        self._lock = threading.Lock()
        self._next = 0

    @contextlib.contextmanager
    def open(self) -> Iterator[tuple[int, Future[Any]]]:
        """A new id and its future, forgotten when the block ends."""
        fut: Future[Any] = Future()
        with self._lock:
            self._next += 1
            rid = self._next
            self._futures[rid] = fut
        try:
            yield rid, fut
        finally:
            with self._lock:
                self._futures.pop(rid, None)

    def resolve(self, rid: Any, value: Any) -> None:
        """Answer request ``rid`` (unknown or already answered ids are ignored)."""
        try:
            key = int(rid)
        except (TypeError, ValueError):
            return
        with self._lock:
            fut = self._futures.get(key)
        if fut is not None and not fut.done():
            fut.set_result(value)

    def fail_all(self, value: Any) -> None:
        """End every waiting request: with ``value``, or raising it if it is an exception."""
        with self._lock:
            futures = list(self._futures.values())
        for fut in futures:
            if not fut.done():
                if isinstance(value, BaseException):
                    fut.set_exception(value)
                else:
                    fut.set_result(value)


def publisher_config_to_json(cfg: PublisherConfig) -> dict[str, Any]:
    """The parts of a :class:`PublisherConfig` the child uses.

    The thread priority is not: the child has its own interpreter lock and runs under
    normal scheduling (in the robot process it is the packing thread's).
    """
    return {"queue_length": cfg.queue_length, "event_queue_length": cfg.event_queue_length,
            "topics": {k: asdict(p) for k, p in cfg.topics.items()},
            "meta_period_s": cfg.meta_period_s, "dims": list(cfg.dims) if cfg.dims else None,
            "poll_period_s": cfg.poll_period_s}


def publisher_config_from_json(d: Mapping[str, Any]) -> PublisherConfig:
    """Inverse of :func:`publisher_config_to_json`."""
    return PublisherConfig(
        queue_length=int(d["queue_length"]), event_queue_length=int(d["event_queue_length"]),
        topics={str(k): TopicPolicy(**p) for k, p in d["topics"].items()},
        meta_period_s=float(d["meta_period_s"]),
        dims=tuple(d["dims"]) if d.get("dims") else None,
        poll_period_s=float(d["poll_period_s"]))


# ---------------------------------------------------------------------- robot process side


class LinkProcess:
    """The robot process's handle on the telemetry process.

    Args:
        robot: Robot name (key expressions).
        zenoh_config_path: Zenoh JSON5 of the robot (``None``: ``deploy/zenoh/sim.json5``).
        listen: Listen endpoints (replace the file's when non-empty).
        publisher_config: Topics, queue, meta period, the snapshot check's dims.
        command_handler: Decides operator commands (runs on this object's command thread;
            must be thread-safe); ``None``: no queryable.
        ring_sizes: Slots of the shared-memory rings. The packing thread's queue is as long
            as the state ring: what falls out of it is a gap the child counts.
        log_dir: Where the child's stderr goes.
        python: Interpreter of the child (default: this one).
        start_timeout_s: Longest wait for the child's session [s].
        request_timeout_s: Longest wait for an answer to :meth:`matching` / :meth:`stats` [s].
        command_rate_per_s, command_burst: The queryable's rate limit per operator.

    :meth:`publish` is the control loop's only call. :meth:`start` raises
    :class:`LinkProcessError` (or the child's configuration error, as text) when the child
    does not come up.
    """

    def __init__(self, robot: str, zenoh_config_path: Path | None, listen: Sequence[str],
                 publisher_config: PublisherConfig, command_handler: CommandHandler | None,
                 *, ring_sizes: RingSizes | None = None, log_dir: Path,
                 python: str | None = None, start_timeout_s: float = 30.0,
                 request_timeout_s: float = 5.0, command_rate_per_s: float = 2.0,
                 command_burst: int = 3) -> None:
        self.robot = robot
        self.zenoh_config_path = zenoh_config_path
        self.listen = list(listen)
        self.publisher_config = publisher_config
        self.command_handler = command_handler
        self.ring_sizes = ring_sizes or RingSizes()
        self._handover: HandoverThread | None = None
        self._spent_handover: HandoverThread | None = None
        self.log_dir = Path(log_dir)
        self.python = python or sys.executable
        self.start_timeout_s = start_timeout_s
        self.request_timeout_s = request_timeout_s
        self.command_rate_per_s = command_rate_per_s
        self.command_burst = command_burst
        self.proc: subprocess.Popen[bytes] | None = None
        self.rings: Rings | None = None
        self.writer: SnapshotWriter | None = None
        self._spent_writer: SnapshotWriter | None = None
        self._chan: Channel | None = None
        self._reader: threading.Thread | None = None
        self._commands: Queue[dict[str, Any] | None] = Queue()
        self._cmd_thread: threading.Thread | None = None
        self._pending = _Pending()
        self._ready: Future[dict[str, Any]] = Future()
        self._stopped: Future[dict[str, Any]] = Future()
        self.final_stats: dict[str, Any] | None = None
        self.commands_handled = 0
        self.exit_code: int | None = None
        self._stop_sent = False
        self._stderr_path = self.log_dir / "telemetry-link.err"

    # ------------------------------------------------------------------ lifetime

    def command_line(self, ctl_fd: int) -> list[str]:
        """Command line of the child."""
        assert self.rings is not None
        spec = {"robot": self.robot,
                "zenoh_config": (str(self.zenoh_config_path)
                                 if self.zenoh_config_path is not None else None),
                "listen": self.listen, "commands": self.command_handler is not None,
                "command_rate_per_s": self.command_rate_per_s,
                "command_burst": self.command_burst,
                "publisher": publisher_config_to_json(self.publisher_config)}
        return [self.python, "-m", "deploy.telemetry.link_process", "--ctl-fd", str(ctl_fd),
                "--ring-fds", ",".join(map(str, self.rings.fds)), "--spec", json.dumps(spec)]

    def start(self) -> None:
        """Make the rings, start the child and wait until its session is open.

        Raises:
            LinkProcessError: the child exited, reported an error, or did not come up within
                ``start_timeout_s`` (it is stopped; everything made is released).
        """
        if self.rings is not None or self.proc is not None:
            raise LinkProcessError("telemetry process: already started")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.rings = Rings.create(self.ring_sizes)
        self.writer = SnapshotWriter(self.rings)
        cfg = self.publisher_config
        self._handover = HandoverThread(  # as long as the ring: it is the buffer
            self.writer, queue_length=self.ring_sizes.state_slots,
            extras_length=cfg.event_queue_length, poll_period_s=cfg.poll_period_s,
            name=f"link-pack-{self.robot}", thread_priority=cfg.thread_priority)
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            theirs.set_inheritable(True)
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH"))
                                                if p)
            with open(self._stderr_path, "wb") as err:
                self.proc = subprocess.Popen(
                    self.command_line(theirs.fileno()), cwd=REPO, env=env,
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                    pass_fds=(theirs.fileno(), *self.rings.fds), start_new_session=True)
        except BaseException:
            ours.close()
            self._release()
            raise
        finally:
            theirs.close()
        self._chan = Channel(ours)
        self._reader = threading.Thread(target=self._read, name=f"link-ctl-{self.robot}",
                                        daemon=True)
        self._reader.start()
        self._cmd_thread = threading.Thread(target=self._serve_commands,
                                            name=f"link-cmd-{self.robot}", daemon=True)
        self._cmd_thread.start()
        try:
            msg = self._ready.result(timeout=self.start_timeout_s)
        except TimeoutError:
            self.stop()
            raise LinkProcessError(
                f"telemetry process did not open its session within "
                f"{self.start_timeout_s:.0f} s: {self.stderr_tail()}") from None
        if msg.get("op") != "ready":
            self.stop()
            raise LinkProcessError(f"telemetry process: {msg.get('message', msg)}")
        log.info("telemetry process pid %d", self.proc.pid)

    def stop_publishing(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """Ask the child to stop its queryable, drain the rings and send the final ``meta``.

        Its session stays open (a viewer may still be receiving) until :meth:`close`.

        Returns:
            The child's final counters (``None`` when it did not report them in time).
        """
        if self.proc is None or self._chan is None or self._stop_sent:
            return self.final_stats
        self._stop_sent = True
        self._close_handover(timeout_s)
        if self.proc.poll() is None and self._chan.send({"op": "stop"}):
            try:
                self.final_stats = self._stopped.result(timeout=timeout_s) or None
            except TimeoutError:
                log.error("telemetry process did not stop within %.0f s", timeout_s)
        return self.final_stats

    def close(self, timeout_s: float = 10.0) -> None:
        """Let the child close its session and exit; stop it if it does not (idempotent)."""
        if self.proc is None:
            self._release()
            return
        self.stop_publishing(timeout_s)
        proc, self.proc = self.proc, None
        if self._chan is not None and proc.poll() is None:
            self._chan.send({"op": "close"})
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.error("telemetry process did not exit within %.0f s: stopping it", timeout_s)
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(proc.pid, sig)
                    proc.wait(timeout=5.0)
                    break
                except ProcessLookupError:
                    break
                except subprocess.TimeoutExpired:
                    continue
        self.exit_code = proc.poll()
        if self.exit_code not in (0, None):
            log.error("telemetry process exited with code %s: %s", self.exit_code,
                      self.stderr_tail())
        if self._chan is not None:
            self._chan.close()
        self._commands.put(None)
        for t in (self._reader, self._cmd_thread):
            if t is not None:
                t.join(2.0)
        self._release()

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """:meth:`stop_publishing` then :meth:`close`; returns the final counters."""
        self.stop_publishing(timeout_s)
        self.close(timeout_s)
        return self.final_stats

    def _close_handover(self, timeout_s: float) -> None:
        h, self._handover = self._handover, None
        if h is not None:
            self._spent_handover = h
            if not h.close(timeout_s):
                log.error("telemetry hand-over thread did not finish within %.0f s", timeout_s)

    def _release(self) -> None:
        self._close_handover(5.0)
        if self.writer is not None:
            self._spent_writer, self.writer = self.writer, None  # publish() is a no-op now
        if self.rings is not None:
            self.rings.close()
            self.rings = None

    @property
    def running(self) -> bool:
        """Whether the child process is alive."""
        return self.proc is not None and self.proc.poll() is None

    def stderr_tail(self, n: int = 2000) -> str:
        """The last ``n`` characters of the child's stderr."""
        try:
            return self._stderr_path.read_text(errors="replace")[-n:]
        except OSError:
            return "(no log)"

    # ------------------------------------------------------------------ control loop

    def publish(self, snapshot: TelemetrySnapshot) -> None:
        """Hand this tick's snapshot over (the loop thread; never blocks, never raises).

        Ownership passes here (the packing thread reads it later): do not mutate it. Before
        :meth:`start` and after :meth:`stop_publishing` it does nothing.
        """
        h = self._handover  # the packing thread is the rings' only producer
        if h is not None:
            h.put(snapshot)

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the snapshots published so far are in the rings (or counted as lost).

        Returns:
            False when the packing thread did not get there within ``timeout_s`` [s].
        """
        h = self._handover
        return True if h is None else h.flush(timeout_s)

    # ------------------------------------------------------------------ requests

    def request(self, op: str, timeout_s: float | None = None) -> Any:
        """Ask the child (``match``, ``stats``); returns its ``value``.

        Raises:
            LinkProcessError: the child is gone or did not answer in time.
        """
        if self._chan is None or not self.running:
            raise LinkProcessError("telemetry process is not running")
        with self._pending.open() as (rid, fut):
            if not self._chan.send({"op": op, "id": rid}):
                raise LinkProcessError("telemetry process: control socket closed, or the "
                                       "process is not reading it")
            try:
                return fut.result(timeout=timeout_s or self.request_timeout_s)
            except TimeoutError:
                raise LinkProcessError(f"telemetry process did not answer {op!r} within "
                                       f"{timeout_s or self.request_timeout_s:.1f} s") from None

    def matching(self) -> bool:
        """Whether a subscriber matches the ``state`` topic (the viewer has subscribed)."""
        return bool(self.request("match"))

    def stats(self) -> dict[str, Any]:
        """The child's counters (live, or the final ones once stopped) and the writer's."""
        out: dict[str, Any] = {"running": self.running}
        if self.running and not self._stop_sent:
            try:
                out.update(self.request("stats", 1.0))
            except LinkProcessError as exc:
                out["error"] = str(exc)
        elif self.final_stats is not None:
            out.update(self.final_stats)
        w = self.writer or self._spent_writer
        if w is not None:
            out["writer"] = {"written": w.written, "oversize": w.oversize,
                             "invalid": w.invalid, "last_invalid": w.last_invalid}
        h = self._handover or self._spent_handover
        if h is not None:
            out["handover"] = {"put": h.put_count, "packed": h.packed, "queued": h.queued,
                               "extras_dropped": h.extras_dropped,
                               "scheduling": h.scheduling}
        out["commands_handled"] = self.commands_handled
        return out

    # ------------------------------------------------------------------ threads

    def _read(self) -> None:
        assert self._chan is not None
        while True:
            try:
                msg = self._chan.recv()
            except (ValueError, msgpack.ExtraData, msgpack.FormatError) as exc:
                log.error("telemetry process: bad control message: %s", exc)
                continue
            except TimeoutError:
                continue
            if msg is None:
                break
            op = msg.get("op")
            if op in ("ready", "error"):
                if not self._ready.done():
                    self._ready.set_result(msg)
            elif op == "command":
                self._commands.put(msg)
            elif op == "reply":
                self._pending.resolve(msg.get("id"), msg.get("value"))
            elif op == "stopped":
                if not self._stopped.done():
                    self._stopped.set_result(msg.get("stats") or {})
            else:
                log.warning("telemetry process: unknown control op %r", op)
        if not self._ready.done():
            self._ready.set_result({"op": "error", "message":
                                    f"exited before it was ready: {self.stderr_tail()}"})
        if not self._stopped.done():
            self._stopped.set_result({})
        self._pending.fail_all(LinkProcessError("telemetry process ended"))

    def _serve_commands(self) -> None:
        while True:
            msg = self._commands.get()
            if msg is None:
                return
            accepted, reason = False, "no command handler"
            if self.command_handler is not None:
                try:
                    accepted, reason = self.command_handler(
                        str(msg["command"]), dict(msg.get("args") or {}),
                        str(msg.get("operator", "")))
                except Exception as exc:  # the reply says why; the robot goes on
                    log.exception("command handler raised on %s", msg.get("command"))
                    accepted, reason = False, f"handler error: {exc}"
            self.commands_handled += 1
            if self._chan is not None:
                self._chan.send({"op": "command_reply", "id": msg.get("id"),
                                 "accepted": bool(accepted), "reason": str(reason)})


# ---------------------------------------------------------------------- the child


class _Forwarder:
    """The child's command handler: asks the robot process and waits for its answer."""

    def __init__(self, chan: Channel, timeout_s: float = 5.0) -> None:
        self.chan = chan
        self.timeout_s = timeout_s
        self._pending = _Pending()

    def __call__(self, command: str, args: dict[str, Any], operator: str) -> tuple[bool, str]:
        with self._pending.open() as (cid, fut):
            if not self.chan.send({"op": "command", "id": cid, "command": command,
                                   "args": args, "operator": operator}):
                return False, "robot process unreachable"
            try:
                accepted, reason = fut.result(timeout=self.timeout_s)
            except TimeoutError:
                return False, f"robot process did not answer within {self.timeout_s:.0f} s"
            return bool(accepted), str(reason)

    def answer(self, msg: Mapping[str, Any]) -> None:
        self._pending.resolve(msg.get("id"), (bool(msg.get("accepted")),
                                              str(msg.get("reason", ""))))

    def fail_all(self) -> None:
        self._pending.fail_all((False, "robot process gone"))


def _child_stats(publisher: TelemetryPublisher, reader: SnapshotReader,
                 commands: CommandServer | None) -> dict[str, Any]:
    s = dict(publisher.stats().__dict__)
    s["scheduling"] = f"own process (pid {os.getpid()})"
    s["cpu_s"] = time.process_time()  # the telemetry process's CPU time so far [s]
    s["ring"] = {"state_read": reader.rings.state.stats.read,
                 "state_lost": reader.rings.state.stats.lost,
                 "events_lost": reader.rings.events.stats.lost,
                 "rfp_lost": reader.rings.rfp.stats.lost,
                 "unknown_layout": reader.unknown_layout, "malformed": reader.malformed}
    if commands is not None:
        s["commands"] = {"served": commands.served, "refused": commands.refused}
    return s


def serve(argv: Sequence[str] | None = None) -> int:
    """Entry point of the child (see the module docstring); returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m deploy.telemetry.link_process",
                                 description="prong telemetry process (started by the robot)")
    ap.add_argument("--ctl-fd", type=int, required=True)
    ap.add_argument("--ring-fds", required=True)
    ap.add_argument("--spec", required=True)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO,
                        format="%(asctime)s telemetry-link %(levelname)s %(name)s: %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the robot process decides when we stop
    chan = Channel(socket.socket(fileno=args.ctl_fd))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        spec = json.loads(args.spec)
        fds = tuple(int(x) for x in args.ring_fds.split(","))
        if len(fds) != 4:
            raise ValueError(f"--ring-fds: expected 4 descriptors, got {len(fds)}")
        rings = Rings.attach(fds)
        cfg = publisher_config_from_json(spec["publisher"])
    except (ValueError, KeyError, TypeError, OSError) as exc:
        chan.send({"op": "error", "message": f"bad arguments: {exc}"})
        return EXIT_USAGE
    try:
        conf = load_config(spec.get("zenoh_config"), listen=spec.get("listen") or None)
    except ZenohConfigError as exc:
        chan.send({"op": "error", "message": f"zenoh configuration: {exc}"})
        return EXIT_USAGE
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        chan.send({"op": "error", "message":
                   f"zenoh session: cannot open with listen {spec.get('listen')}: {exc} "
                   f"(is the port taken?)"})
        return EXIT_RUNTIME_FAULT
    reader = SnapshotReader(rings)
    publisher = TelemetryPublisher(session, str(spec["robot"]), cfg)

    def feed() -> int:
        k = 0
        for b in reader.events():
            publisher.enqueue_events(b.tick, b.time_s, b.events, index=b.seq)
            k += 1
        for n, snap in reader.snapshots(limit=cfg.queue_length):
            publisher.enqueue(snap, copy=False, index=n)
            k += 1
        return k

    forwarder = _Forwarder(chan)
    commands: CommandServer | None = None
    probe = None
    told_to_stop = False
    try:
        publisher.start(feed=feed)
        if spec.get("commands"):
            commands = CommandServer(session, str(spec["robot"]), forwarder,
                                     rate_per_s=float(spec.get("command_rate_per_s", 2.0)),
                                     burst=int(spec.get("command_burst", 3)))
            commands.start()
        probe = session.declare_publisher(topic_key(str(spec["robot"]), "state"))
        chan.send({"op": "ready", "pid": os.getpid()})
        while not stop.is_set():
            try:
                msg = chan.recv(timeout_s=0.5)
            except TimeoutError:
                continue
            except (ValueError, msgpack.ExtraData, msgpack.FormatError) as exc:
                log.error("bad control message: %s", exc)
                continue
            if msg is None:
                log.warning("robot process closed the control socket: stopping")
                break
            op = msg.get("op")
            if op == "stop":
                told_to_stop = True
                break
            if op == "command_reply":
                forwarder.answer(msg)
            elif op == "match":
                chan.send({"op": "reply", "id": msg.get("id"),
                           "value": subscriber_matches(probe)})
            elif op == "stats":
                chan.send({"op": "reply", "id": msg.get("id"),
                           "value": _child_stats(publisher, reader, commands)})
            else:
                log.warning("unknown control op %r", op)
    finally:
        forwarder.fail_all()
        if commands is not None:
            commands.stop()
        if probe is not None:
            probe.undeclare()
        ended = publisher.stop(timeout_s=5.0)
        chan.send({"op": "stopped", "stats": {**_child_stats(publisher, reader, commands),
                                              "thread_ended": ended}})
    if told_to_stop:  # keep the session until the robot process has let the viewer finish
        _wait_close(chan, stop, _child_stats(publisher, reader, commands))
    session.close()
    rings.close()
    chan.close()
    return EXIT_OK


def _wait_close(chan: Channel, stop: threading.Event, final: dict[str, Any]) -> None:
    """Answer ``stats`` and ``match`` until ``close``, end of file or SIGTERM.

    ``stats`` gets the final counters, ``match`` False (nothing is published any more).
    """
    while not stop.is_set():
        try:
            msg = chan.recv(timeout_s=0.5)
        except TimeoutError:
            continue
        except (ValueError, msgpack.ExtraData, msgpack.FormatError):
            continue
        if msg is None or msg.get("op") == "close":
            return
        if msg.get("op") in ("stats", "match"):
            chan.send({"op": "reply", "id": msg.get("id"),
                       "value": final if msg["op"] == "stats" else False})


def _main() -> None:
    try:
        code = serve()
    except Exception:
        logging.getLogger(__name__).exception("telemetry process failed")
        code = EXIT_RUNTIME_FAULT
    sys.exit(code)


if __name__ == "__main__":
    _main()


__all__ = ["Channel", "LinkProcess", "LinkProcessError", "RingSizes", "serve"]
