"""Screenshot of the Rerun web viewer showing a recording, via headless Debian Chromium.

``python -m tools.viewer.screenshot REC.rrd OUT.png`` serves the recording with
``rerun --serve-web`` bound to 127.0.0.1 (analytics disabled in a private state directory),
opens it in headless Chromium with a fresh profile and no background networking, waits for
the viewer to render, and saves the picture.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Sequence
from pathlib import Path

from tools.telemetry.zenoh_config import free_tcp_port

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars")


def find_chromium() -> str | None:
    """Path of a Chromium executable, or None."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(rrd: Path, out: Path, *, width: int = 1600, height: int = 900,
               render_wait_s: float = 25.0) -> Path:
    """Render ``rrd`` in the web viewer and save a PNG to ``out``; returns ``out``."""
    from tools.viewer.app import _wait_port
    from tools.viewer.rerun_env import prepare_rerun_environment, rerun_cli

    chromium = find_chromium()
    if chromium is None:
        raise FileNotFoundError("chromium not installed (apt-get install -y chromium)")
    with tempfile.TemporaryDirectory(prefix="prong-shot-") as tmp:
        env = prepare_rerun_environment(Path(tmp) / "rerun")
        web_port, grpc_port = free_tcp_port(), free_tcp_port()
        server = subprocess.Popen(
            [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
             str(web_port), "--port", str(grpc_port), "--hide-welcome-screen", str(rrd)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)
        try:
            _wait_port("127.0.0.1", web_port, 30.0)
            time.sleep(1.0)
            url = (f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
                   f"{grpc_port}%2Fproxy")
            out.parent.mkdir(parents=True, exist_ok=True)
            cdp_port = free_tcp_port()
            browser = subprocess.Popen(
                [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={tmp}/chromium",
                 f"--window-size={width},{height}", f"--remote-debugging-port={cdp_port}",
                 "--remote-debugging-address=127.0.0.1", "--remote-allow-origins=*", url],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)
            try:
                _wait_port("127.0.0.1", cdp_port, 30.0)
                time.sleep(render_wait_s)  # the wasm viewer compiles and renders in real time
                png = _cdp_screenshot(cdp_port)
            finally:
                os.killpg(browser.pid, signal.SIGTERM)
                try:
                    browser.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(browser.pid, signal.SIGKILL)
                    browser.wait(timeout=10)
            out.write_bytes(png)
        finally:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait(timeout=10)
    if not out.exists():
        raise RuntimeError(f"chromium wrote no screenshot at {out}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="python -m tools.viewer.screenshot", description=__doc__)
    p.add_argument("rrd", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--wait", type=float, default=25.0, help="render time budget [s]")
    a = p.parse_args(argv)
    screenshot(a.rrd, a.out, render_wait_s=a.wait)
    print(a.out)
    return 0


def _cdp_screenshot(port: int, timeout_s: float = 60.0) -> bytes:
    """Capture the first page of a Chromium on ``port`` via the DevTools protocol (PNG)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
        pages = [t for t in json.loads(r.read()) if t.get("type") == "page"]
    if not pages:
        raise RuntimeError("chromium has no page to capture")
    ws_url = pages[0]["webSocketDebuggerUrl"]
    path = ws_url.split(f"127.0.0.1:{port}", 1)[1]
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                      f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                      "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = sock.recv(4096)
            if not chunk:
                raise RuntimeError("DevTools websocket handshake failed")
            head += chunk
        if not head.startswith(b"HTTP/1.1 101"):
            raise RuntimeError(f"DevTools refused the websocket: {head[:200]!r}")
        buf = head.split(b"\r\n\r\n", 1)[1]
        msg = json.dumps({"id": 1, "method": "Page.captureScreenshot",
                          "params": {"format": "png"}}).encode()
        mask = os.urandom(4)
        header = bytes([0x81]) + (bytes([0x80 | len(msg)]) if len(msg) < 126
                                  else bytes([0x80 | 126]) + struct.pack(">H", len(msg)))
        sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(msg)))

        def read(n: int) -> bytes:
            nonlocal buf
            while len(buf) < n:
                chunk = sock.recv(1 << 20)
                if not chunk:
                    raise RuntimeError("DevTools websocket closed")
                buf += chunk
            data, buf = buf[:n], buf[n:]
            return data

        payload = b""
        while True:
            b0, b1 = read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", read(8))[0]
            payload += read(n)
            if b0 & 0x80:  # final fragment
                reply = json.loads(payload)
                if reply.get("id") == 1:
                    if "error" in reply:
                        raise RuntimeError(f"captureScreenshot: {reply['error']}")
                    return base64.b64decode(reply["result"]["data"])
                payload = b""


if __name__ == "__main__":
    sys.exit(main())
