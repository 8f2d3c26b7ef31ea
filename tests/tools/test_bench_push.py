"""tools/bench_push.py: cases, push profile, static limit (real SUF), failures (real MuJoCo)."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np
import pytest

from hal.description import RobotDescription
from hal.exit_codes import EXIT_OK, EXIT_USAGE
from hal.sim import conventions as conv
from hal.sim.model import build_mujoco_model
from suf.cli import main as suf_main
from suf.monitor import SufMonitor
from tests.tools.help_checks import assert_help_shows_defaults
from tools import bench_push as bp
from wbc.model import RobotModel, build_model


@pytest.fixture(scope="module")
def rm(anymal: RobotDescription) -> RobotModel:
    return build_model(anymal)


# --------------------------------------------------------------------------------------------
# Cases and command line


def test_cases_parse_and_defaults() -> None:
    assert bp.parse_cases("stand:+x, prongs:-y") == (bp.Case("stand", "+x"),
                                                     bp.Case("prongs", "-y"))
    assert bp.parse_cases("prongs:+x-y")[0].slug == "prongs_px_my"
    main = bp.default_cases()
    assert len(main) == 8 and {c.direction for c in main} == set(bp.MAIN_DIRECTIONS)
    assert len(bp.default_cases(diagonals=True)) == 16
    for unit in (bp.Case("stand", d).unit for d in bp.DIRECTIONS):
        assert unit[2] == 0.0 and math.isclose(float(np.linalg.norm(unit)), 1.0)
    for bad, msg in (("", "no case"), ("stand", "posture:direction"), ("sit:+x", "posture"),
                     ("stand:+z", "direction"), ("stand:+x,stand:+x", "twice")):
        with pytest.raises(ValueError, match=msg):
            bp.parse_cases(bad)


@pytest.mark.parametrize("argv", [["--cases", "sit:+x"], ["--cases", "stand:+x", "--diagonals"],
                                  ["--ramp-rate", "0"], ["--suf-rate", "-1"]])
def test_usage_errors_exit_2(argv: list[str], tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bp.cli([*argv, "--out", str(tmp_path)])
    assert exc.value.code == EXIT_USAGE
    assert "error:" in capsys.readouterr().err


def test_help_shows_defaults_and_quick_options(tmp_path: Path) -> None:
    assert_help_shows_defaults(bp.build_parser())
    opts = bp.parse_args(["--quick", "--out", str(tmp_path)])
    assert opts.cases == (bp.Case("stand", "+x"),) and opts.ramp_rate_N_s == bp.QUICK_RAMP_N_S
    assert bp.parse_args(["--out", str(tmp_path)]).ramp_rate_N_s == bp.DEFAULT_RAMP_N_S
    readme = bp.REPO / "README.md"
    tracked = bp.tracked_files([readme, bp.REPO / "out" / "x.npz", tmp_path / "y.npz"])
    assert tracked == ([readme] if (bp.REPO / ".git").exists() else [])


def test_push_profile_ramps_to_the_margin() -> None:
    p = bp.push_profile((0.0, -1.0, 0.0), 123.4, 5.0, 7.0)
    f_end = 1.3 * 123.4
    assert np.allclose(p.force_N, (0.0, -f_end, 0.0)) and p.point_base_m == (0.0, 0.0, 0.0)
    assert math.isclose(p.ramp_s, f_end / 5.0) and p.start_s == 7.0 and p.hold_s > 10.0
    assert p.scale(7.0) == 0.0 and math.isclose(p.scale(7.0 + 2.0) * f_end, 10.0)
    for args in (((0, 0, 0), 100.0, 5.0), ((1, 0, 0), 0.0, 5.0), ((1, 0, 0), 100.0, 0.0)):
        with pytest.raises(ValueError):
            bp.push_profile(*args, start_s=1.0)


# --------------------------------------------------------------------------------------------
# Static limit: the project's SUF, in-process vs the CLI


def _cli_single(case: dict[str, Any], direction: np.ndarray, tmp_path: Path) -> float:
    path = tmp_path / "case.json"
    path.write_text(json.dumps(case))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = suf_main(["compute", "--case", str(path), "--method", "single", "--direction",
                       *(str(float(x)) for x in direction), "--json"])
    assert rc == EXIT_OK
    return float(json.loads(buf.getvalue())["suf"])


def test_static_limits_match_the_suf_cli(rm: RobotModel, tmp_path: Path) -> None:
    limit = bp.StaticLimit(rm)
    monitor = SufMonitor(rm, limit_blas=False)
    expected = {("stand", "+x"): 148.0, ("stand", "-x"): 148.0, ("stand", "+y"): 123.0,
                ("prongs", "+x"): 148.0, ("prongs", "+y"): 148.0}
    for (posture, d), value in expected.items():
        case = bp.Case(posture, d)
        q, contacts = bp.nominal_pose(rm, posture), bp.stance(rm, posture)
        res = limit(q, contacts, case.unit)
        assert res.status == "optimal" and abs(res.suf_N - value) < 1.0, (case, res.suf_N)
        if posture == "stand":
            cli = _cli_single(monitor.case_dict(q, contacts), case.unit, tmp_path)
            assert math.isclose(res.suf_N, cli, rel_tol=1e-6), (case, res.suf_N, cli)
    assert bp.stance(rm, "prongs")[-2:] == tuple(rm.prong_frame_ids)


# --------------------------------------------------------------------------------------------
# Failure detector on real MuJoCo states


def _truth(desc: RobotDescription, q_pin: np.ndarray) -> dict[str, Any]:
    model, index = build_mujoco_model(desc)
    data = mujoco.MjData(model)
    data.qpos[index.qpos_slice] = conv.q_pin_to_mj(q_pin)
    mujoco.mj_forward(model, data)
    return bp.read_truth(model, data, index)


def _rolled(q: np.ndarray, roll_rad: float) -> np.ndarray:
    out = q.copy()
    out[3:7] = (math.sin(roll_rad / 2), 0.0, 0.0, math.cos(roll_rad / 2))  # x, y, z, w
    return out


def test_failure_detector_on_mujoco_states(anymal: RobotDescription, rm: RobotModel) -> None:
    for posture in bp.POSTURES:
        t = _truth(anymal, bp.nominal_pose(rm, posture))
        assert bp.failures(t, origin_xy_m=t["base_pos_m"][:2]) == [], posture
        assert t["tilt_rad"] < 1e-9 and t["link_contacts"] == []
    stand = bp.nominal_pose(rm, "stand")
    low = stand.copy()
    low[2] = 0.08  # torso on the ground, legs through the floor
    t = _truth(anymal, low)
    fired = bp.failures(t)
    assert fired[:2] == ["base_low", "link_contact"] and "tilt" not in fired
    assert any(n.startswith("base/") for n in t["link_contacts"])
    on_side = _rolled(stand, math.radians(90.0))
    on_side[2] = 0.2  # lying on its side
    assert bp.failures(_truth(anymal, on_side))[:1] == ["tilt"]
    in_air = _rolled(stand, math.radians(35.0))
    in_air[2] = 1.5
    t = _truth(anymal, in_air)
    assert bp.failures(t) == ["tilt"] and math.isclose(math.degrees(t["tilt_rad"]), 35.0)
    t = _truth(anymal, stand)
    assert bp.failures(t, safe_path=True) == ["safe_path"]
    assert bp.failures(t, fault="controller: x") == ["safe_path"]
    assert bp.failures(t, origin_xy_m=t["base_pos_m"][:2] + np.array([0.2, 0.2])) == ["carried"]
    assert bp.failures(t, origin_xy_m=t["base_pos_m"][:2] + np.array([0.2, 0.0])) == []


def test_recorder_origin_2cm_force_and_first_failure() -> None:
    stops: list[int] = []
    rec = bp.PushRecorder(start_s=1.0, tau_max_Nm=np.full(12, 40.0),
                          stop=lambda: stops.append(1))

    def tick(t: float, x: float, f: float, **kw: Any) -> SimpleNamespace:
        truth = {"t_s": t, "base_pos_m": np.array([x, 0.0, 0.5]), "tilt_rad": 0.0,
                 "link_contacts": [], "push_N": np.array([f, 0.0, 0.0]), "q": np.zeros(19)}
        base = {"truth": truth, "phase": "STAND", "wbc": None, "safe_path": False,
                "suf": None, "fault": None}
        return SimpleNamespace(**{**base, **kw})

    rec(tick(0.5, 0.01, 0.0, ext_force=None))
    rec(tick(1.0, 0.1, 0.0, ext_force=np.array([1.0, 2.0, 3.0])))
    rec(tick(2.0, 0.125, 50.0, ext_force=None))
    rec(tick(3.0, 0.4, 100.0, ext_force=None))
    rec(tick(3.5, 0.5, 110.0, ext_force=None, safe_path=True))
    assert rec.phase_at_push == "STAND" and np.allclose(rec.origin_xy_m, (0.1, 0.0))
    assert rec.force_at_disp_N == 50.0 and stops == [1]
    assert rec.failure is not None and rec.failure["criterion"] == "carried"
    assert rec.failure["force_N"] == 100.0 and not rec.failure["before_push"]
    a = rec.arrays()
    assert a["ext_force_N"].shape == (5, 3) and np.isnan(a["ext_force_N"][0]).all()
    assert np.allclose(a["ext_force_N"][1], (1.0, 2.0, 3.0)) and a["phase"].dtype.kind == "U"
    est = SimpleNamespace(ext=SimpleNamespace(force_world_N=np.ones(3), valid=True))
    assert bp.ext_force_of(est)[0] and np.allclose(bp.ext_force_of(est)[1], 1.0)  # type: ignore[arg-type]
    assert not bp.ext_force_of(SimpleNamespace())[0]  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# One closed-loop run


@pytest.mark.slow
def test_quick_run_pushes_to_failure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = bp.cli(["--quick", "--plots", "--out", str(tmp_path)])
    assert rc == EXIT_OK
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("push to failure") and "stand:+x" in "\n".join(lines[:-1])
    res = json.loads(lines[-1])
    assert {"date", "machine", "options", "cases", "wall_s", "cpu_s"} <= set(res)
    assert "yardstick" in res["machine"]
    (c,) = res["cases"]
    assert c["case"] == "stand:+x" and c["phase_at_push"] == "STAND"
    assert abs(c["static_limit_N"] - 148.0) < 2.0 and not c["failure_before_push"]
    assert c["failed"] == (c["criterion"] in bp.CRITERIA)
    if c["failed"]:
        assert 0.0 < c["failure_force_N"] <= c["f_end_N"] + 1e-6
    with np.load(c["series"]) as z:
        assert {"t_s", "push_N", "base_pos_m", "tilt_deg", "phase", "tau_ratio_cmd",
                "suf_N"} <= set(z.files)
        assert z["push_N"].shape == (z["t_s"].size, 3) and np.all(z["push_N"][:, 1:] == 0.0)
        assert z["push_N"][-1, 0] > 0.0
        # the supervisor's push ratio and the run's scalars (what the figures read)
        assert z["push_ratio"].shape == z["t_s"].shape and float(z["push_start_s"]) == 1.0
        assert np.all(z["push_ratio"] >= 0.0) and float(z["push_ratio"].max()) > 0.0
        assert (math.isfinite(float(z["failure_t_s"])) == c["failed"]
                and str(z["criterion"]) == (c["criterion"] if c["failed"] else ""))
    assert c["suf_worker"] is not None  # the SUF worker ran in the loop
    assert res["mode"] == "cases" and c["lower_requests"] is not None
    # the figures from this run's series, in --out
    assert sorted(Path(f).name for f in res["figures"]) == sorted(
        [bp.FORCE_DISP_PNG, bp.STAND_MARGIN_PNG])
    for f in res["figures"]:
        assert Path(f).parent == tmp_path and Path(f).read_bytes()[:4] == b"\x89PNG"


# --------------------------------------------------------------------------------------------
# Random pushes while standing (--random): the draw (real SUF limits), its rules, success


def test_random_draw_is_seeded_and_keeps_its_rules(rm: RobotModel) -> None:
    limit = bp.StaticLimit(rm)
    pushes = bp.draw_random_pushes(limit, 3, seed=7)
    assert [p.label for p in pushes] == ["beyond#00", "beyond#01", "beyond#02",
                                         "below#00", "below#01", "below#02"]
    assert bp.draw_random_pushes(limit, 3, seed=7) == pushes
    assert bp.draw_random_pushes(limit, 3, seed=8) != pushes
    # a group draws the same pushes alone (its own stream)
    assert bp.draw_random_pushes(limit, 3, 7, ("below",)) == pushes[3:]
    q_s, q_p = bp.nominal_pose(rm, "stand"), rm.q_on_prongs()
    c_s, c_p = bp.stance(rm, "stand"), bp.stance(rm, "prongs")
    streams = {g: np.random.default_rng([7, i]) for i, g in enumerate(bp.RANDOM_GROUPS)}
    for p in pushes:
        d = p.unit
        assert 0.0 <= p.angle_deg < 360.0 and d[2] == 0.0
        assert math.isclose(limit(q_s, c_s, d).suf_N, p.limit_stand_N)
        assert math.isclose(limit(q_p, c_p, d).suf_N, p.limit_prongs_N)
        assert 10.0 <= p.rate_N_s <= 100.0
        # replay the stream: the rejected directions broke the rule, the kept one keeps it
        rng = streams[p.group]
        for _ in range(p.redraws):
            a = math.radians(float(rng.uniform(0.0, 360.0)))
            u = np.array([math.cos(a), math.sin(a), 0.0])
            assert p.group == "beyond"
            assert limit(q_p, c_p, u).suf_N < 1.2 * limit(q_s, c_s, u).suf_N
        assert math.isclose(float(rng.uniform(0.0, 360.0)), p.angle_deg)
        if p.group == "beyond":
            assert p.limit_prongs_N >= 1.2 * p.limit_stand_N
            assert math.isclose(p.peak_N, min(1.05 * p.limit_stand_N, 0.9 * p.limit_prongs_N))
        else:
            frac = float(rng.uniform(0.2, 0.5))
            assert math.isclose(p.peak_N, frac * p.limit_stand_N) and p.redraws == 0
            assert 0.2 * p.limit_stand_N <= p.peak_N <= 0.5 * p.limit_stand_N
        assert math.isclose(float(rng.uniform(10.0, 100.0)), p.rate_N_s)
        prof = p.profile()
        assert math.isclose(float(np.linalg.norm(prof.force_N)), p.peak_N)
        assert np.allclose(np.asarray(prof.force_N) / p.peak_N, d)
        assert prof.start_s == 2.0 and prof.hold_s == 3.0
        assert math.isclose(prof.ramp_s, p.peak_N / p.rate_N_s)
        assert math.isclose(p.duration_s, 2.0 + prof.ramp_s + 3.0 + 0.5)
    for bad in ({"n": 0, "seed": 1}, {"n": 1, "seed": -1}, {"n": 1, "seed": 1, "groups": ("x",)}):
        with pytest.raises(ValueError):
            bp.draw_random_pushes(limit, **bad)  # type: ignore[arg-type]


def test_random_success_rules_and_groups() -> None:
    ok = {"failed": False, "final_phase": "ON_PRONGS", "left_stand_N": 120.0,
          "left_stand_t_s": 3.1, "lower_requests": 4}
    assert bp.random_success("beyond", ok)
    assert not bp.random_success("beyond", {**ok, "final_phase": "LOWER_TO_PRONGS"})
    assert not bp.random_success("beyond", {**ok, "failed": True})
    assert not bp.random_success("below", ok)
    still = {"failed": False, "final_phase": "STAND", "left_stand_N": None,
             "left_stand_t_s": None, "lower_requests": 0}
    assert bp.random_success("below", still)
    assert not bp.random_success("below", {**still, "lower_requests": 1})
    assert bp.parse_groups("below, beyond") == ("beyond", "below")
    for bad in ("", "up"):
        with pytest.raises(ValueError):
            bp.parse_groups(bad)
    g = {"successes": 19, "n": 20}
    assert bp.random_count_line("beyond", g) == "beyond standing: 19/20 end ON_PRONGS with no fall"
    assert bp.random_count_line("below", g).startswith("below half: 19/20 ")


@pytest.mark.parametrize("argv", [["--random", "0"], ["--random", "-3"],
                                  ["--random", "2", "--cases", "stand:+x"],
                                  ["--random", "2", "--quick"], ["--random", "2", "--plots"],
                                  ["--random", "2", "--random-groups", "up"],
                                  ["--random", "2", "--seed", "-1"], ["--seed", "3"],
                                  ["--random-groups", "below"], ["--from", "."],
                                  ["--figures-dir", "x"], ["--plots", "--report", "x"],
                                  ["--plots", "--from", "/nonexistent/folder"]])
def test_random_and_plot_usage_errors_exit_2(argv: list[str], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bp.cli([*argv, "--out", str(tmp_path)])
    assert exc.value.code == EXIT_USAGE
    assert "error:" in capsys.readouterr().err


def test_random_options(tmp_path: Path) -> None:
    opts = bp.parse_args(["--random", "4", "--seed", "5", "--random-groups", "below",
                          "--out", str(tmp_path)])
    assert (opts.random_n, opts.seed, opts.random_groups) == (4, 5, ("below",))
    opts = bp.parse_args(["--random", "20", "--out", str(tmp_path)])
    assert opts.seed == 1 and opts.random_groups == ("beyond", "below")
    assert bp.parse_args(["--out", str(tmp_path)]).random_n is None


# --------------------------------------------------------------------------------------------
# Figures from saved series


def _synthetic_series(folder: Path, case: bp.Case, *, new_format: bool) -> None:
    """A series as the recorder writes it (new format: push_ratio and the run's scalars)."""
    t = np.arange(0.0, 6.0, 0.0025)
    f = np.clip(t - 1.0, 0.0, None) * 30.0
    unit = case.unit
    pos = np.zeros((t.size, 3))
    pos[:, 2] = 0.5
    pos[:, :2] = np.outer(1e-4 * f, unit[:2])
    phase = np.where(t < 4.0, "STAND", "LOWER_TO_PRONGS") if case.posture == "stand" else (
        np.full(t.size, "ON_PRONGS"))
    ext = np.outer(f * 1.05, unit)
    ext[:100] = np.nan
    z: dict[str, Any] = {"t_s": t, "push_N": np.outer(f, unit), "base_pos_m": pos,
                         "tilt_deg": np.zeros(t.size), "phase": phase.astype(str),
                         "tau_ratio_cmd": np.full(t.size, 0.5), "suf_N": np.full(t.size, 100.0),
                         "ext_force_N": ext}
    if new_format:
        z.update(push_ratio=f / 150.0, push_start_s=np.float64(1.0),
                 failure_t_s=np.float64(5.5), criterion=np.asarray("carried"),
                 f_end_N=np.float64(190.0))
    np.savez_compressed(bp.series_path(folder, case), **z)


def test_plots_from_saved_series(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "series"
    src.mkdir()
    _synthetic_series(src, bp.Case("stand", "+x"), new_format=True)
    _synthetic_series(src, bp.Case("prongs", "+x"), new_format=False)
    _synthetic_series(src, bp.Case("stand", "-y"), new_format=False)
    series = bp.load_series(src)
    assert list(series) == [bp.Case("stand", "+x"), bp.Case("stand", "-y"),
                            bp.Case("prongs", "+x")]
    new, old = series[bp.Case("stand", "+x")], series[bp.Case("stand", "-y")]
    assert bp.push_start_index(new) == bp.push_start_index(old) == 400  # t = 1 s
    assert bp.failure_mark(new) == (2200, "carried")
    assert bp.failure_mark(old) == (old["t_s"].size - 1, "end of series")
    assert bp.failure_mark(old, {"failed": False}) is None
    assert bp.failure_mark(old, {"failed": True, "failure_t_s": 2.0,
                                 "criterion": "tilt"}) == (800, "tilt")
    assert bp.lowering_index(new) == 1600
    # a report as the tool prints it (the last JSON line of a log)
    log = tmp_path / "run.log"
    log.write_text("noise\n" + json.dumps({"bench": "push", "cases": [
        {"case": "stand:-y", "failed": True, "failure_t_s": 3.0, "criterion": "safe_path",
         "push_start_s": 1.0}]}) + "\n")
    assert set(bp.read_report(log)) == {"stand:-y"}
    figs = tmp_path / "figs"
    copies = tmp_path / "copies"
    rc = bp.cli(["--plots", "--from", str(src), "--out", str(figs), "--report", str(log),
                 "--figures-dir", str(copies)])
    assert rc == EXIT_OK
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["mode"] == "plots" and len(res["figures"]) == 4
    for name in (bp.FORCE_DISP_PNG, bp.STAND_MARGIN_PNG):
        for folder in (figs, copies):
            assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", folder / name
    # only the cases asked for (a run with --plots draws its own cases only)
    only = bp.make_plots(src, tmp_path / "only", cases=[bp.Case("prongs", "+x")])
    assert [f.name for f in only] == [bp.FORCE_DISP_PNG]  # no standing case: no margin plot
    with pytest.raises(ValueError, match="no bench_push"):
        bp.make_plots(src, tmp_path / "none", cases=[bp.Case("prongs", "-y")])
    # without --out the figures go next to the series
    assert bp.parse_args(["--plots", "--from", str(src)]).out_dir == src
    empty = tmp_path / "empty.log"
    empty.write_text("no report here\n")
    with pytest.raises(ValueError, match="no JSON line"):
        bp.read_report(empty)
    with pytest.raises(ValueError, match="no series"):
        bp.plot_force_displacement({}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="no standing"):
        bp.plot_stand_margin({bp.Case("prongs", "+x"): series[bp.Case("prongs", "+x")]},
                             tmp_path / "x.png")
