"""tools/bench_wbc.py runs end to end with tiny sizes and prints its figures as one JSON object on
the last line (no timing asserts: the figures are checked for shape and accounting)."""

from __future__ import annotations

import json

import pytest

from tools import bench_wbc


def test_quick_run_prints_one_json_object_on_the_last_line(capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    assert bench_wbc.main(["--seconds", "0.5", "--minutes", "0.05", "--tsid-ticks", "5",
                           "--json"]) == 0
    out = capsys.readouterr().out
    r = json.loads(out.strip().splitlines()[-1])
    assert {"date", "machine", "loadavg_start", "loadavg_end", "targets_ms", "default_backend",
            "closed_loop", "replay", "replay_tick", "verdict", "tsid", "memory"} <= set(r)
    assert r["default_backend"] in bench_wbc.BACKENDS
    assert set(r["closed_loop"]) == set(bench_wbc.BACKENDS)
    for b in bench_wbc.BACKENDS:
        cl = r["closed_loop"][b]
        assert set(cl["phases"]) == set(bench_wbc.PHASES)
        stand = cl["phases"]["STAND"]
        assert stand["ticks"] == 200  # 0.5 s at 400 Hz, all standing
        for col in ("estimate", "model", "build", "solve", "controller", "control", "tick",
                    "receive"):
            s = stand[col]
            assert s["n"] == 200 and 0.0 < s["median_ms"] <= s["p99_ms"] <= s["max_ms"]
        assert cl["phases"]["ON_PRONGS"]["ticks"] == 0
        assert cl["phases"]["ON_PRONGS"]["tick"]["median_ms"] is None
        assert cl["trial"]["controller_fault"] is None

        rp = r["replay"][b]
        assert rp["recorded_with"] == bench_wbc.BACKENDS[0] and rp["ticks"] == 200
        assert rp["phases"]["STAND"]["compute_cpu"]["n"] == 200
        rt = r["replay_tick"][b]
        assert rt["ticks"] == 200 and rt["controller_fault"] is None
        assert set(r["verdict"][b]) == set(bench_wbc.PHASES)
        assert r["verdict"][b]["STAND"]["controller"] in (True, False)
        assert r["verdict"][b]["RISE"]["controller"] is None  # no ticks in that phase

    tsid = r["tsid"]
    assert ("skipped" in tsid and "tsid" in tsid["skipped"]) or tsid["tick"]["n"] == 5
    m = r["memory"]
    assert m["rss_start_MB"] > 0 and m["rss_end_MB"] > 0 and m["rss_max_MB"] >= m["rss_end_MB"]
    assert m["ticks"] > 0 and m["controller_fault"] is None
    assert m["target"].startswith("< 400 MB")


def test_unknown_backend_is_refused() -> None:
    with pytest.raises(SystemExit):
        bench_wbc.main(["--backends", "osqp"])
