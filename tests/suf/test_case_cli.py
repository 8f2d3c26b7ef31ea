from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from suf import SufInputError, load_case, parse_case

ROOT = Path(__file__).resolve().parents[2]
CASES = ROOT / "examples" / "cases"


def _good() -> dict:
    return json.loads((CASES / "manipulation_prongs.json").read_text())


def test_example_cases_parse():
    for p in sorted(CASES.glob("*.json")):
        case = load_case(p)
        prob = case.problem()
        assert prob.G.shape[0] == 6


@pytest.mark.parametrize(("mutate", "field"), [
    (lambda d: d.update(extra=1), "extra"),
    (lambda d: d.update(q=d["q"][:-1]), "q"),
    (lambda d: d["q"].__setitem__(6, 2.0), "q"),
    (lambda d: d.update(contacts=["NOPE_FOOT"]), "contacts[0]"),
    (lambda d: d["contacts"].__setitem__(4, {"parent": "base", "position": [0, 0]}),
     "contacts[4].position"),
    (lambda d: d["contacts"].__setitem__(4, {"parent": "base", "position": [0, 0, 0],
                                             "colour": 1}), "contacts[4].colour"),
    (lambda d: d["contacts"].__setitem__(4, {"parent": "base", "position": [0, 0, 0],
                                             "normal": [0, 0, 2]}), "contacts[4].normal"),
    (lambda d: d.update(end_effector="hand"), "end_effector"),
    (lambda d: d.update(mu=-1), "mu"),
    (lambda d: d.update(tau_max=[1.0] * 3), "tau_max"),
    (lambda d: d.update(urdf="robot.urdf"), "urdf"),
    (lambda d: d.pop("mu"), "mu"),
])
def test_bad_case_names_the_field(mutate, field):
    d = _good()
    mutate(d)
    with pytest.raises(SufInputError) as exc:
        parse_case(d)
    assert str(exc.value).startswith(field)


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "suf", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_cli_compute_json():
    out = _run("compute", "--case", str(CASES / "manipulation_prongs.json"), "--method",
               "exact", "--json")
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(obj) == {"suf", "direction", "method", "status", "time_ms"}
    assert obj["method"] == "exact" and obj["status"] == "optimal"
    assert obj["suf"] > 0 and len(obj["direction"]) == 3
    ref = load_case(CASES / "manipulation_prongs.json")
    from suf import compute_suf
    assert obj["suf"] == pytest.approx(compute_suf(ref.problem()).suf_N, rel=1e-9)


def test_cli_bad_case_exit_code_2(tmp_path):
    d = _good()
    d["q"][3:7] = [0.1, 0.0, 0.0, 0.9]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    out = _run("compute", "--case", str(p))
    assert out.returncode == 2
    assert "q:" in out.stderr and "quaternion" in out.stderr
    p.write_text("{not json")
    out = _run("compute", "--case", str(p))
    assert out.returncode == 2 and "not valid JSON" in out.stderr
