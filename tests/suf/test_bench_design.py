from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suf.bench import pycapacity_suf, run_bench
from suf.case import load_case
from suf.cli import DEFAULT_OUT, build_parser
from suf.conic_nb import cache_dir
from suf.design import DesignEvaluator
from suf.exact import ExactSolver
from suf.robust import AffineSolver, compiled_code_cached, ensure_compiled

ROOT = Path(__file__).resolve().parents[2]


def test_pycapacity_agrees_with_exact():
    prob = load_case(ROOT / "examples/cases/manipulation_prongs.json").problem()
    suf, t_ms = pycapacity_suf(prob)
    assert t_ms > 0
    assert suf == pytest.approx(ExactSolver().solve(prob).suf_N, rel=1e-4)


def test_bench_small_run(tmp_path):
    rep = run_bench(n_configs=1, seed=3, out_dir=tmp_path, n_directions=64, progress=False)
    assert Path(rep["figure"]).is_file()
    for key, c in rep["cases"].items():
        assert c["n"] == 1
        rel = c["relative_suf"]
        assert rel["affine"]["max"] <= 1 + 1e-6, key
        assert rel["quadratic"]["max"] <= 1 + 1e-6, key
        assert rel["fibonacci"]["max"] <= 1 + 1e-9, key
        assert rel["single"]["min"] >= 1 - 1e-9, key
        assert rel["pycapacity"]["median"] == pytest.approx(1.0, rel=1e-3), key
    assert "exact" in rep["table"]


def test_design_evaluator_places_feet_and_end_effector():
    import pinocchio as pin
    ev = DesignEvaluator(prongs=True, limits="urdf")
    p = ev.evaluate(0.4, 0.22, 0.45)
    assert p.ok and p.suf_N > 0
    pin.framesForwardKinematics(ev.model, ev.data, p.q)
    ee = ev.data.oMf[ev.model.getFrameId("j2s6s200_end_effector")].translation
    assert np.allclose(ee, [0.8, 0.2, 0.4], atol=1e-4)
    lf = ev.data.oMf[ev.model.getFrameId("LF_FOOT")].translation
    assert np.allclose(lf, [0.4, 0.22, 0.0], atol=1e-4)
    # URDF limits: the 20 N·m Kinova wrist caps the SUF below ~80 N, prongs or not.
    q = ev.evaluate(0.4, 0.22, 0.45)
    no = DesignEvaluator(prongs=False, limits="urdf").evaluate(0.4, 0.22, 0.45)
    assert q.suf_N < 80.0 and no.suf_N < 80.0


def test_figures_go_under_out_by_default_never_into_docs(capsys):
    for cmd in ("bench", "design"):
        args = build_parser().parse_args([cmd])
        assert args.out == DEFAULT_OUT == Path("out") / "suf"
        with pytest.raises(SystemExit) as info:
            build_parser().parse_args([cmd, "--help"])
        assert info.value.code == 0
        assert "(default: out/suf)" in capsys.readouterr().out


def test_compiled_conic_code_is_cached_on_disk_in_an_ignored_folder():
    AffineSolver()  # compiles, or loads from numba's cache
    assert compiled_code_cached()  # numba wrote (or found) its cache for this source
    said: list[str] = []
    assert ensure_compiled(announce=said.append) < 5.0 and said == []  # loaded: no message
    folder = Path(cache_dir())
    if folder.is_relative_to(ROOT):  # inside the repository: git must ignore it
        probe = folder / "conic_nb._ipm-0.py311.nbi"
        res = subprocess.run(["git", "check-ignore", "-q", str(probe)], cwd=ROOT, check=False)
        assert res.returncode == 0, f"{folder} is not ignored by git"


def test_cli_bench_writes_into_out_and_says_where(tmp_path):
    out = subprocess.run([sys.executable, "-m", "suf", "bench", "--n-configs", "1",
                          "--n-directions", "64", "--out", str(tmp_path / "b")], cwd=ROOT,
                         capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr[-2000:]
    fig = tmp_path / "b" / "suf_fig4_boxplot.png"
    assert fig.is_file()
    assert f"wrote {fig}" in out.stdout.splitlines()


@pytest.mark.slow
def test_cli_design_quick(tmp_path):
    out = subprocess.run([sys.executable, "-m", "suf", "design", "--quick", "--out",
                          str(tmp_path), "--json"], cwd=ROOT, capture_output=True, text=True,
                         timeout=280)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    obj = json.loads(lines[-1])
    assert set(obj["optima"]) >= {"urdf/prongs", "urdf/no prongs"}
    for f in obj["figures"]:
        assert Path(f).is_file()
        assert f"wrote {f}" in lines  # each file's place is printed
    assert {Path(f).name for f in obj["figures"]} == {
        "suf_fig5_height.png", "suf_fig3_rfp.png", "suf_fig3_rfp.rrd"}
    assert (tmp_path / "suf_fig3_rfp.rrd").stat().st_size > 1000
    # the study's total: how many designs, the best one
    assert obj["total"] in lines and obj["total"].startswith("Total: 6 optimal designs")
    assert obj["n_evaluations"] > 100
    best = max(obj["optima"], key=lambda k: obj["optima"][k]["suf_exact_N"])
    assert obj["best"]["design"] == best
    # Fig. 3 shows a stance where the prongs matter (40 N·m legs, lowest base height)
    f3 = obj["fig3"]
    assert f3["limits"] == "legs40" and f3["b_z"] == pytest.approx(0.28)
    assert f3["suf_prongs_N"] > 1.1 * f3["suf_no_prongs_N"]
    assert "KFE" in f3["binding_no_prongs"] or "HFE" in f3["binding_no_prongs"]
