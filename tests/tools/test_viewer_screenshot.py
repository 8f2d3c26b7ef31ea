"""The Rerun web viewer in headless Chromium: a real picture of a real recording."""

from __future__ import annotations

import ipaddress
import os
import threading
import time

import psutil
import pytest

from hal.exit_codes import EXIT_USAGE
from tools.viewer.screenshot import (
    MAX_DOMINANT,
    MIN_COLOURS,
    find_chromium,
    main,
    screenshot,
    when_fragment,
)

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason="chromium not installed (apt-get install -y chromium)")


def _live_members(pgids: set[int]) -> list[int]:
    """Pids of living (non-zombie) processes in the given process groups."""
    out = []
    for p in psutil.process_iter():
        try:
            if os.getpgid(p.pid) in pgids and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p.pid)
        except (psutil.NoSuchProcess, ProcessLookupError, PermissionError):
            continue
    return out


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_web_viewer_screenshot_shows_the_recording(tmp_path):
    from tools.viewer.demo_recording import record

    rrd = tmp_path / "trial.rrd"
    stats = record(rrd, seconds=1.5)
    assert stats["viewer"]["exit_code"] == 0

    started: list[int] = []
    bad: list[str] = []
    stop = threading.Event()

    def watch() -> None:  # every socket of every process the tool starts stays on loopback
        while not stop.is_set():
            for pid in list(started):
                try:
                    procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
                except psutil.NoSuchProcess:
                    continue
                for p in procs:
                    try:
                        conns = p.net_connections(kind="inet")
                    except (psutil.NoSuchProcess, psutil.AccessDenied):
                        continue
                    for c in conns:
                        for addr in (c.laddr, c.raddr):
                            if addr and not ipaddress.ip_address(addr.ip).is_loopback:
                                bad.append(f"pid {p.pid} {p.name()}: {c}")
            time.sleep(0.1)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        rep = screenshot(rrd, tmp_path / "viewer.png", width=1280, height=720, timeout_s=240,
                         on_spawn=started.append)
    finally:
        stop.set()
        watcher.join(5)
    png = rep.path.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    assert Image.open(rep.path).size == (1280, 720)
    # Not the blank/loading page: thousands of colours, no single colour over 90 %.
    assert rep.colours >= MIN_COLOURS and rep.dominant <= MAX_DOMINANT, rep
    assert bad == [], bad[:5]
    assert len(started) == 2
    # Nothing the tool started survives it (rerun's launcher child, chromium's helpers).
    assert _live_members(set(started)) == []


def test_a_missing_recording_is_a_usage_error_with_one_line(tmp_path, capsys):
    assert main([str(tmp_path / "none.rrd"), str(tmp_path / "x.png")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such recording" in err
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "none.rrd"), str(tmp_path / "x.png"), "--at", "-1"])
    assert exc.value.code == EXIT_USAGE


def test_the_time_cursor_goes_into_the_viewer_url_fragment():
    assert when_fragment("controller_time", None) == ""
    assert when_fragment("controller_time", 19.5) == "#when=controller_time@19.5s"
