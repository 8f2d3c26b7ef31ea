"""Keep Rerun on this machine: usage statistics off, state in a directory the tool owns.

Rerun ships a usage-statistics sink. :func:`prepare_rerun_environment` points XDG_CONFIG_HOME,
XDG_DATA_HOME and XDG_CACHE_HOME at a directory the tool controls, runs
``rerun analytics disable`` there (which writes ``rerun/analytics.json`` with
``analytics_enabled: false``) and leaves OpenTelemetry export off (``TELEMETRY_ENABLED``
unset to false). Call it before importing :mod:`rerun` in a process, and pass the returned
environment to any child process (``rerun --serve-web``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path


def rerun_cli() -> str:
    """Path of the ``rerun`` executable of this interpreter's environment."""
    cand = Path(sys.executable).with_name("rerun")
    if cand.exists():
        return str(cand)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("rerun CLI not found (install rerun-sdk)")
    return found


def prepare_rerun_environment(state_dir: str | Path) -> dict[str, str]:
    """Disable Rerun analytics under ``state_dir`` and set this process's environment.

    Returns:
        The environment (a copy of ``os.environ`` after the change) for child processes.

    Raises:
        RuntimeError: when analytics could not be confirmed disabled.
    """
    root = Path(state_dir).resolve()
    for sub in ("config", "data", "cache"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    os.environ["XDG_CONFIG_HOME"] = str(root / "config")
    os.environ["XDG_DATA_HOME"] = str(root / "data")
    os.environ["XDG_CACHE_HOME"] = str(root / "cache")
    os.environ["TELEMETRY_ENABLED"] = "false"
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)
    os.environ.pop("RERUN_TELEMETRY_ENDPOINT", None)
    env = dict(os.environ)
    subprocess.run([rerun_cli(), "analytics", "disable"], env=env, check=True,
                   capture_output=True, timeout=60)
    cfg = root / "config" / "rerun" / "analytics.json"
    try:
        enabled = json.loads(cfg.read_text()).get("analytics_enabled")
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"rerun analytics config not written at {cfg}: {exc}") from exc
    if enabled is not False:
        raise RuntimeError(f"{cfg}: analytics_enabled is {enabled!r}, expected false")
    return env
