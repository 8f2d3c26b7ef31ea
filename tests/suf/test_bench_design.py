from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suf.bench import pycapacity_suf, run_bench
from suf.case import load_case
from suf.design import DesignEvaluator
from suf.exact import ExactSolver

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


@pytest.mark.slow
def test_cli_design_quick(tmp_path):
    out = subprocess.run([sys.executable, "-m", "suf", "design", "--quick", "--out",
                          str(tmp_path), "--json"], cwd=ROOT, capture_output=True, text=True,
                         timeout=280)
    assert out.returncode == 0, out.stderr[-2000:]
    obj = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(obj["optima"]) >= {"urdf/prongs", "urdf/no prongs"}
    for f in obj["figures"]:
        assert Path(f).is_file()
    assert (tmp_path / "suf_fig3_rfp.rrd").stat().st_size > 1000
