"""tools/bench_telemetry.py runs end to end (tiny sizes) and its figures are consistent."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.bench_telemetry import miss_verdicts, within_noise

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_quick_json_is_one_object_with_consistent_counts():
    out = subprocess.run(
        [sys.executable, "tools/bench_telemetry.py", "--quick", "--json",
         "--scenarios", "no_telemetry,detached,stalled,probe", "--flood-n", "100",
         "--flood-rates", "400"], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    loop = r["loop"]
    assert set(loop) == {"no_telemetry", "detached", "stalled", "probe"}
    for name in ("detached", "stalled", "probe"):
        s = loop[name]
        pub = s["publisher"]
        assert pub["enqueued"] == s["ticks"] == s["enqueue_us"]["n"]
        assert pub["processed"] + pub["queue_dropped"] == pub["enqueued"]
        assert s["enqueue_cpu_us"]["p99"] <= s["enqueue_cpu_us"]["max"]
    assert "enqueue_us" not in loop["no_telemetry"]
    lat = r["latency"]
    assert lat["final_received"] and lat["state_received"] + lat["state_missed"] == \
        loop["probe"]["publisher"]["published_state"]
    t = r["throughput"]["400"]
    assert t["offered"] == 100 and t["state_logged"] + t["state_missed"] == 100
    assert set(r["misses_vs_detached"]) == {"no_telemetry", "stalled", "probe"}


def test_noise_verdicts():
    assert within_noise(100, 110) and not within_noise(10, 60)
    quiet = {"no_telemetry": {"overruns": 10, "overruns_per_round": [5, 5]},
             "detached": {"overruns": 10, "overruns_per_round": [5, 5]},
             "viewer": {"overruns": 60, "overruns_per_round": [30, 30]},
             "stalled": {"overruns": 12, "overruns_per_round": [6, 6]}}
    assert miss_verdicts(quiet) == {"no_telemetry": "equal", "viewer": "different",
                                    "stalled": "equal"}
    noisy = {**quiet, "detached": {"overruns": 20, "overruns_per_round": [2, 18]}}
    assert miss_verdicts(noisy)["viewer"].startswith("inconclusive")
    assert miss_verdicts(noisy)["stalled"] == "equal"
    fewer = {**quiet, "viewer": {"overruns": 0, "overruns_per_round": [0, 0]}}
    assert miss_verdicts(fewer)["viewer"] == "fewer"
