"""tools/trial_plots.py end to end with short runs: the real closed loop, real figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tools import trial_plots

PUSH_KEYS = {"force_N", "phase_at_push", "peak_knee_tau_Nm", "knee_tau_before_Nm",
             "knee_tau_hold_mean_Nm", "knee_delta_Nm", "torque_amplification_NmPerN",
             "knee_dev_peak_Nm", "torque_amplification_peak_NmPerN", "disp_x_hold_mean_mm",
             "disp_x_peak_mm", "compliance_mm_per_N", "disp_after_release_mm",
             "prong_force_x_hold_mean_N", "foot_force_x_hold_mean_N",
             "max_abs_tau_ratio_cmd", "controller_fault", "bank", "sim_s", "wall_s"}


def test_push_profile_window_and_bad_spec() -> None:
    with pytest.raises(ValueError, match="seconds"):
        trial_plots.RunSpec("x", 0.0, script=())
    stand, prongs = trial_plots.push_specs(quick=False)
    assert stand.push is not None and prongs.push is not None
    assert prongs.push.start_s == 7.0 and prongs.push.hold_s == 5.0
    assert prongs.push.force_N == (30.0, 0.0, 0.0) and stand.script == ()
    assert stand.seconds > stand.push.end_s and prongs.seconds > prongs.push.end_s


@pytest.mark.slow
def test_quick_run_writes_figures_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    rc = trial_plots.cli(["--quick", "--json", "--out-dir", str(tmp_path)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("trial_phases", "trial_push_fig7"):
        png = Path(res["figures"][name])
        assert png.parent == tmp_path and png.name == f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert {"date", "machine", "quick", "full", "push"} <= set(res)
    full = res["full"]
    assert [p["phase"] for p in full["phases"]][:2] == ["STAND", "LOWER_TO_PRONGS"]
    assert full["controller_fault"] is None
    assert 0.0 < full["max_abs_tau_ratio_cmd"] <= 1.0 + 1e-6
    push = res["push"]
    for run in ("standing", "prongs"):
        assert PUSH_KEYS <= set(push[run])
        assert push[run]["controller_fault"] is None
        assert push[run]["bank"]["cone_violations"] == 0
        assert np.isfinite(push[run]["peak_knee_tau_Nm"]) and push[run]["force_N"] == 30.0
    assert push["standing"]["phase_at_push"] == "STAND"
    assert push["prongs"]["phase_at_push"] == "ON_PRONGS"
    assert {"peak_knee_tau_ratio", "torque_amplification_ratio", "compliance_ratio",
            "knee_torque_lower_on_prongs", "torso_stiffer_on_prongs"} <= set(push["compare"])
    # the standing robot yields to a 30 N push by less than a few mm (the controller resists
    # the estimated push), and comes back after the release
    assert 0.0 < push["standing"]["disp_x_hold_mean_mm"] < 5.0
    assert push["standing"]["disp_after_release_mm"] < push["standing"]["disp_x_peak_mm"]
