"""tools/bench_hal.py runs end to end with tiny sizes and prints its figures as JSON (no timing
asserts: the figures are checked for shape and for the frame accounting they rest on)."""

from __future__ import annotations

import json
import math

import pytest

from tools import bench_hal


def test_quick_run_prints_one_json_object_on_the_last_line(capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    assert bench_hal.main(["--ticks", "50", "--quick", "--json"]) == 0
    out = capsys.readouterr().out
    r = json.loads(out.strip().splitlines()[-1])
    assert {"date", "machine", "codec", "driver_tick", "round_trip", "sim_lockstep",
            "sim_realtime", "bus_load"} <= set(r)
    assert r["machine"] == bench_hal.MACHINE and "CPUs" in r["machine"]

    codec = r["codec"]
    for frame in ("command", "state"):
        for op in ("encode", "decode"):
            ours, theirs = codec[f"{frame}_{op}_us"], codec[f"cantools_{frame}_{op}_us"]
            assert ours > 0 and theirs > 0
            assert math.isclose(codec[f"ratio_{frame}_{op}"], theirs / ours)

    d = r["driver_tick"]
    assert d["ticks"] == 50 and d["wall"]["n"] == 50 and d["cpu"]["n"] == 50
    assert d["valid"], d["counters"]  # every tick: 12 states + 3 IMU frames, none lost/late
    assert d["counters"]["tx_frames"] == 12 * (50 + 100)  # 100 warm-up ticks
    assert 0 < d["wall"]["median_ms"] <= d["wall"]["p99_ms"]

    v = r["round_trip"]["virtual"]
    assert v["round_trip"]["n"] == 50 and v["incomplete_ticks"] == 0
    assert v["counters"]["lost"] == 0 and v["lockstep_timeouts"] == 0
    assert "skipped" in r["round_trip"]["udp_multicast"]
    assert "skipped" in r["sim_realtime"]["udp_multicast"]

    s = r["sim_lockstep"]
    assert s["periods"] == 50 and s["substeps"] == 5
    assert math.isclose(s["physics_steps_per_s"], 5 * s["periods_per_s"])
    assert math.isclose(s["real_time_factor"], s["periods_per_s"] / 400.0)

    rt = r["sim_realtime"]["virtual_in_process"]
    assert rt["rate_hz"] == 1000.0 and rt["bank_periods"] > 0 and rt["late_periods"] >= 0

    bl = r["bus_load"]
    assert bl["computed"]["400"]["classic_leg"] == pytest.approx(0.324)  # 2400 x 135 µs
    assert bl["computed"]["1000"]["classic_leg"] == pytest.approx(0.81)
    assert bl["computed"]["400"]["fd_leg"] < bl["computed"]["400"]["classic_leg"]
    for rate in ("400", "1000"):  # the meter sees exactly the computed frames
        m = bl["measured"][rate]
        assert set(m) == {"can0", "can1", "can2", "can3", "can4"}
        assert m["can0"] == pytest.approx(bl["computed"][rate]["classic_leg"], rel=0.01)
        assert m["can4"] == pytest.approx(bl["computed"][rate]["classic_imu"], rel=0.01)


def test_table_output_and_argument_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_hal.main(["--ticks", "20", "--quick"]) == 0
    out = capsys.readouterr().out
    assert "1. codec" in out and "5. bus load" in out and "udp_multicast  skipped" in out
    with pytest.raises(SystemExit):
        bench_hal.parse_args(["--ticks", "0"])
    assert "--ticks must be >= 1" in capsys.readouterr().err
