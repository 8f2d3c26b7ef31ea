"""Screenshot of the Rerun web viewer showing a recording, via headless Debian Chromium.

``python -m tools.viewer.screenshot REC.rrd OUT.png`` serves the recording with
``rerun --serve-web`` bound to 127.0.0.1 (analytics disabled in a private state directory),
opens it in headless Chromium (fresh profile, no background networking, DevTools on
127.0.0.1 only) and drives the page over the DevTools protocol: navigate, wait until the
WebAssembly viewer has drawn the whole recording, then ``Page.captureScreenshot``.

Why not ``chromium --screenshot``: it fires at the page's load event, long before the wasm
viewer has compiled, connected and ingested the data (the picture is the loading screen).
Readiness here is "two consecutive captures ``settle_s`` apart are identical and both look
rendered" (:func:`looks_rendered`: thousands of colours, not one flat page; the viewer follows
the stream, so the picture changes until the last row is in), bounded by ``timeout_s``.

Rendering: there is no GPU; the viewer runs on WebGL over SwiftShader (ANGLE's software
renderer, ``--use-angle=swiftshader --enable-unsafe-swiftshader``). With those two flags
``--disable-gpu`` can stay on (Chromium 150: the viewer renders either way, its top bar says
"Software rasterizer"). Chromium does not fall back to SwiftShader for WebGL by itself, hence
``--enable-unsafe-swiftshader``.

Every process is started in its own process group and killed as a group (the ``rerun``
launcher execs a child viewer binary that would otherwise outlive ``terminate()``).

Exit codes (docs/exit_codes.md): 0 written, 1 a step failed while running (server, browser,
DevTools, still a loading screen at the timeout), 2 bad arguments, a missing recording or no
Chromium on the machine (a configuration error: the message says how to install it).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from hal.exit_codes import EXIT_OK, EXIT_RUNTIME_FAULT, EXIT_USAGE

CHROMIUM_FLAGS: tuple[str, ...] = (
    "--headless",  # Chromium >= 132: the new headless mode (same as --headless=new)
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-default-apps",
    "--disable-extensions",
    "--metrics-recording-only",
    "--password-store=basic",
    # WebGL on SwiftShader (software): the wasm viewer needs a WebGL context.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
    "--mute-audio",
    # Nothing leaves the machine: every host name but the loopback fails to resolve, so no
    # DNS query is made. The web viewer otherwise asks fonts.googleapis.com (Inter font),
    # api.github.com (latest release), tel.rerun.io (its own usage statistics, separate from
    # the SDK's) and app.rerun.io (examples manifest).
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    "--dns-prefetch-disable",
)
"""Chromium flags: headless, no background traffic, SwiftShader WebGL (see the module docstring)."""


class ScreenshotError(RuntimeError):
    """The screenshot could not be taken (the message says which step failed)."""


def find_chromium() -> str | None:
    """Path of a Chromium executable, or None."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class ShotReport:
    """What happened while taking the screenshot.

    Attributes:
        path: The PNG written.
        seconds: Wall time from launching Chromium to the final capture [s].
        captures: Captures taken while waiting for the picture to settle.
        settled: True when two consecutive captures were identical (else the timeout hit).
        pids: Every process started (rerun server, chromium), all ended on return.
        colours: Distinct colours of the picture (see :func:`looks_rendered`).
        dominant: Fraction of its pixels in the commonest colour.
        refused_urls: Requests the page tried outside 127.0.0.1 (all failed unresolved).
    """

    path: Path
    seconds: float
    captures: int
    settled: bool
    pids: list[int] = field(default_factory=list)
    colours: int = 0
    dominant: float = 1.0
    refused_urls: list[str] = field(default_factory=list)


def start_group(cmd: Sequence[str], env: dict[str, str],
                log: IO[bytes] | int) -> subprocess.Popen[bytes]:
    """Start ``cmd`` in a new session (its own process group), output to ``log``."""
    return subprocess.Popen(list(cmd), env=env, stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def stop_group(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """SIGTERM the process group of ``proc``, SIGKILL it after ``timeout_s`` [s]; reap."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
        if sig == signal.SIGTERM:
            # The leader is gone; make sure no member of its group survives it.
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return


def screenshot(rrd: Path, out: Path, *, width: int = 1600, height: int = 900,
               timeout_s: float = 180.0, settle_s: float = 5.0, at_s: float | None = None,
               timeline: str = "controller_time",
               on_spawn: Callable[[int], None] | None = None) -> ShotReport:
    """Render ``rrd`` in the Rerun web viewer and save a PNG to ``out``.

    Args:
        rrd: Recording to show.
        out: PNG to write (parent directories are created).
        width: Window width [px].
        height: Window height [px].
        timeout_s: Longest wait for the picture to settle [s]; the last capture is kept.
        settle_s: Interval between the captures that must be identical [s].
        at_s: Time cursor on ``timeline`` [s] (None: the viewer follows the recording to its
            end).
        timeline: Timeline of ``at_s`` (a duration timeline).
        on_spawn: Called with the pid of each process started (tests watch their sockets).

    Raises:
        FileNotFoundError: Chromium or the rrd file is missing.
        ScreenshotError: a step failed (server, browser, DevTools, blank page).
    """
    from deploy.telemetry.zenoh_config import free_tcp_port
    from tools.viewer.app import _wait_port
    from tools.viewer.rerun_env import prepare_rerun_environment, rerun_cli

    chromium = find_chromium()
    if chromium is None:
        raise FileNotFoundError("chromium not installed (apt-get install -y chromium)")
    if not rrd.is_file():
        raise FileNotFoundError(f"rrd: no such recording {rrd}")
    procs: list[subprocess.Popen[bytes]] = []
    with tempfile.TemporaryDirectory(prefix="prong-shot-") as tmp_s:
        tmp = Path(tmp_s)
        env = prepare_rerun_environment(tmp / "rerun")
        web_port, grpc_port = free_tcp_port(), free_tcp_port()
        with open(tmp / "rerun.log", "wb") as rlog, open(tmp / "chromium.log", "wb") as clog:
            try:
                server = start_group(
                    [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                     str(web_port), "--port", str(grpc_port), "--hide-welcome-screen",
                     str(rrd)], env, rlog)
                procs.append(server)
                if on_spawn:
                    on_spawn(server.pid)
                try:
                    _wait_port("127.0.0.1", web_port, 30.0)
                    _wait_port("127.0.0.1", grpc_port, 30.0)
                except TimeoutError as exc:
                    raise ScreenshotError(f"rerun --serve-web: {exc}; log: "
                                          f"{_tail(tmp / 'rerun.log')}") from exc
                proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy" + when_fragment(timeline,
                                                                                     at_s)
                url = (f"http://127.0.0.1:{web_port}/?url="
                       f"{urllib.parse.quote(proxy, safe='')}&renderer=webgl")
                profile = tmp / "chromium-profile"
                t0 = time.monotonic()
                browser = start_group(
                    [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                     f"--window-size={width},{height}", "--remote-debugging-port=0",
                     "--remote-debugging-address=127.0.0.1", "about:blank"], env, clog)
                procs.append(browser)
                if on_spawn:
                    on_spawn(browser.pid)
                ws_url = _devtools_page(profile, browser, timeout_s=30.0)
                png, captures, settled, external = asyncio.run(
                    _capture_when_settled(ws_url, url, width, height, timeout_s, settle_s))
                seconds = time.monotonic() - t0
            except ScreenshotError as exc:
                raise ScreenshotError(f"{exc} (chromium log: {_tail(tmp / 'chromium.log')})") \
                    from exc
            finally:
                for p in reversed(procs):
                    stop_group(p)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(png)
    colours, dominant = image_stats(png)
    return ShotReport(out, seconds, captures, settled, [p.pid for p in procs], colours,
                      dominant, external)


def when_fragment(timeline: str, at_s: float | None) -> str:
    """The viewer-URL fragment that puts the time cursor at ``at_s`` [s] on ``timeline``.

    Rerun's viewer URLs take ``#when=<timeline>@<time>`` (a duration as ``<seconds>s``); the
    viewer opens paused there instead of following the recording to its end.
    """
    if at_s is None:
        return ""
    return f"#when={timeline}@{at_s:g}s"


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return "(no log)"


def _devtools_page(profile: Path, browser: subprocess.Popen[bytes], timeout_s: float) -> str:
    """WebSocket URL of the browser's first page (from DevToolsActivePort, no port race)."""
    import urllib.request

    marker = profile / "DevToolsActivePort"
    deadline = time.monotonic() + timeout_s
    while not marker.exists():
        if browser.poll() is not None:
            raise ScreenshotError(f"chromium exited with code {browser.returncode}")
        if time.monotonic() > deadline:
            raise ScreenshotError(f"chromium wrote no {marker.name} within {timeout_s:.0f} s")
        time.sleep(0.1)
    port = 0
    while time.monotonic() < deadline:
        lines = marker.read_text().split()
        if lines and lines[0].isdigit():
            port = int(lines[0])
            break
        time.sleep(0.1)
    if not port:
        raise ScreenshotError(f"{marker}: no port")
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.loads(r.read()) if t.get("type") == "page"]
        except OSError:
            pages = []
        if pages:
            return str(pages[0]["webSocketDebuggerUrl"])
        time.sleep(0.2)
    raise ScreenshotError("chromium has no page to capture")


class _Cdp:
    """Minimal DevTools-protocol client over one page websocket.

    A reader task dispatches replies to their callers and records the URL of every request
    the page tries outside 127.0.0.1 (Chromium's host resolver fails them: see
    :data:`CHROMIUM_FLAGS`).
    """

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self._id = 0
        self._waiting: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self.external: list[str] = []
        self._reader = asyncio.get_running_loop().create_task(self._read())

    async def _read(self) -> None:
        try:
            async for raw in self.ws:
                msg = json.loads(raw)
                fut = self._waiting.pop(msg.get("id", -1), None)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                elif msg.get("method") == "Network.requestWillBeSent":
                    url = str(msg["params"]["request"]["url"])
                    host = urllib.parse.urlsplit(url).hostname or ""
                    if url.startswith(("http", "ws")) and host not in ("127.0.0.1", "localhost"):
                        self.external.append(url)
        except Exception as exc:  # connection gone: fail every pending call
            for fut in self._waiting.values():
                if not fut.done():
                    fut.set_exception(ScreenshotError(f"DevTools connection lost: {exc}"))

    async def call(self, method: str, params: dict[str, Any] | None = None,
                   timeout_s: float = 60.0) -> dict[str, Any]:
        """Send one command and wait for its reply [s]."""
        self._id += 1
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting[self._id] = fut
        await self.ws.send(json.dumps({"id": self._id, "method": method,
                                       "params": params or {}}))
        try:
            msg = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise ScreenshotError(f"DevTools {method}: no answer within {timeout_s:.0f} s") \
                from None
        if "error" in msg:
            raise ScreenshotError(f"DevTools {method}: {msg['error']}")
        return dict(msg.get("result", {}))

    def close(self) -> None:
        """Stop the reader task."""
        self._reader.cancel()


async def _capture_when_settled(ws_url: str, url: str, width: int, height: int,
                                timeout_s: float, settle_s: float
                                ) -> tuple[bytes, int, bool, list[str]]:
    import websockets

    async with websockets.connect(ws_url, max_size=1 << 28, open_timeout=30) as ws:
        cdp = _Cdp(ws)
        try:
            png, captures, settled = await _settle(cdp, url, width, height, timeout_s,
                                                   settle_s)
        finally:
            cdp.close()
        return png, captures, settled, sorted(set(cdp.external))


async def _settle(cdp: _Cdp, url: str, width: int, height: int, timeout_s: float,
                  settle_s: float) -> tuple[bytes, int, bool]:
    await cdp.call("Emulation.setDeviceMetricsOverride",
                   {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
    await cdp.call("Network.enable")
    await cdp.call("Page.enable")
    nav = await cdp.call("Page.navigate", {"url": url})
    if nav.get("errorText"):
        raise ScreenshotError(f"navigate {url}: {nav['errorText']}")
    deadline = time.monotonic() + timeout_s
    previous: bytes | None = None
    captures = 0
    while True:
        await asyncio.sleep(settle_s)
        shot = await cdp.call("Page.captureScreenshot", {"format": "png"}, timeout_s=120)
        png = base64.b64decode(shot["data"])
        captures += 1
        rendered = looks_rendered(png)
        if rendered and png == previous:
            return png, captures, True
        previous = png if rendered else None
        if time.monotonic() > deadline:
            if not rendered:
                colors, dominant = image_stats(png)
                raise ScreenshotError(
                    f"still a loading screen after {timeout_s:.0f} s ({colors} colours, "
                    f"{100 * dominant:.0f} % one colour)")
            return png, captures, False


def image_stats(png: bytes) -> tuple[int, float]:
    """Distinct colours of a PNG and the fraction of its pixels in the commonest colour."""
    import io

    import numpy as np
    from PIL import Image

    px = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    packed = (px[:, 0].astype(np.uint32) << 16) | (px[:, 1].astype(np.uint32) << 8) | px[:, 2]
    _, counts = np.unique(packed, return_counts=True)
    return int(counts.size), float(counts.max() / packed.size)


MIN_COLOURS = 1000
MAX_DOMINANT = 0.9


def looks_rendered(png: bytes) -> bool:
    """True when a capture shows the viewer's panels, not the blank or loading page.

    The page before the wasm viewer runs is one or two flat colours (2 colours, 94 % one
    colour); the viewer with a recording has thousands of colours (shaded 3-D,
    anti-aliased plots and text: about 14 000, at most 70 % one colour).
    """
    colors, dominant = image_stats(png)
    return colors >= MIN_COLOURS and dominant <= MAX_DOMINANT


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: prints the PNG path and the report as one JSON line."""
    p = argparse.ArgumentParser(prog="python -m tools.viewer.screenshot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rrd", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--width", type=int, default=1600, help="[px]")
    p.add_argument("--height", type=int, default=900, help="[px]")
    p.add_argument("--timeout", type=float, default=180.0, help="longest render wait [s]")
    p.add_argument("--settle", type=float, default=5.0,
                   help="interval of the identical captures that end the wait [s]")
    p.add_argument("--at", type=float, default=None, metavar="SECONDS",
                   help="time cursor on --timeline [s] (default: the end of the recording)")
    p.add_argument("--timeline", default="controller_time", help="timeline of --at")
    a = p.parse_args(argv)
    for name in ("width", "height", "timeout", "settle"):
        if not getattr(a, name) > 0:
            p.error(f"--{name} {getattr(a, name)}: must be > 0")
    if a.at is not None and not a.at >= 0:
        p.error(f"--at {a.at}: must be >= 0 [s]")
    try:
        a.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"screenshot: cannot make the folder of {a.out}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        rep = screenshot(a.rrd, a.out, width=a.width, height=a.height, timeout_s=a.timeout,
                         settle_s=a.settle, at_s=a.at, timeline=a.timeline)
    except FileNotFoundError as exc:
        print(f"screenshot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ScreenshotError as exc:
        print(f"screenshot: {exc}", file=sys.stderr)
        return EXIT_RUNTIME_FAULT
    print(json.dumps({"path": str(rep.path), "seconds": round(rep.seconds, 1),
                      "captures": rep.captures, "settled": rep.settled,
                      "colours": rep.colours, "dominant": round(rep.dominant, 3),
                      "refused_urls": rep.refused_urls}))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
