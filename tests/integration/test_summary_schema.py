"""The run summary is typed JSON and follows docs/summary.schema.json (a real run of the robot
runtime over the in-process sim bank, and of deploy/run_robot --summary)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from deploy.runtime import RobotRuntime, RuntimeConfig

REPO = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((REPO / "docs" / "summary.schema.json").read_text())


def _validator() -> jsonschema.Draft202012Validator:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    return jsonschema.Draft202012Validator(SCHEMA)


def _strict_json(summary: dict[str, Any]) -> dict[str, Any]:
    """Round trip through JSON without NaN or infinities (the summary must have none)."""
    return json.loads(json.dumps(summary, allow_nan=False))


@pytest.fixture(scope="module")
def summary(anymal) -> dict[str, Any]:
    rt = RobotRuntime(RuntimeConfig(robot=str(anymal.source), trial="stand", suf_rate_hz=0.0,
                                    silence_timeout_s=1.0), anymal)
    try:
        rt.start()
        rt.run(0.5)
    finally:
        out = rt.stop()
    return out


def test_the_runtime_summary_follows_the_schema(summary) -> None:
    doc = _strict_json(summary)
    _validator().validate(doc)
    assert doc["ticks"] == 200 and doc["rate_hz"] == 400.0
    assert isinstance(doc["config"]["sim"], bool)


def test_the_schema_rejects_what_a_summary_must_not_be(summary) -> None:
    v = _validator()
    doc = _strict_json(summary)
    for key, bad in (("rate_hz", "400.0"), ("trial_finished", "True"), ("ticks", 1.5),
                     ("relaxed_ticks", {"damping": 3})):
        broken = dict(doc)
        broken[key] = bad
        assert not v.is_valid(broken), key
    missing = {k: x for k, x in doc.items() if k != "external_force"}
    assert not v.is_valid(missing)


@pytest.mark.slow
def test_run_robot_writes_a_summary_that_follows_the_schema(tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, "-m", "deploy.run_robot", "--sim", "--trial", "stand",
                           "--duration", "0.3", "--summary", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    _validator().validate(doc)
