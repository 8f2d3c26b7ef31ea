"""Plot the whole-body-control trials closed over CAN with the sim bank (docs/trials.md).

Run ``.venv/bin/python tools/trial_plots.py`` (writes the figures under ``out/trial_plots/``,
prints the numbers; ``--out DIR`` writes them to ``DIR``, e.g. ``docs/figures``) or
``... --json`` (the same numbers as one JSON object on the last line); ``--quick`` shortens
every run (for tests; the figures then show only the first phases and a short push).

Every run is the robot process as ``deploy/run_robot --sim`` composes it,
:class:`deploy.runtime.RobotRuntime` (driver -> estimator -> supervisor -> phases -> HQP ->
command), talking to the MuJoCo :class:`hal.sim.bank.SimBank` over in-process python-can
virtual buses in lockstep (the bus paces the loop, deterministic); no SUF worker runs in the
loop. The controller sees only the CAN frames; the sim's ground truth (base pose, foot and
prong-tip positions, push force, contact forces) is read between ticks through the runtime's
``truth`` probe, while the bank waits for the next command set, and only recorded for plotting.

1. ``full``: the default script (stand, lower onto the prongs, free the front legs, place them,
   lean right and free the left legs, place them, rise, stand) -> ``trial_phases.png``: base
   height, foot and prong-tip heights with the phase bands, and the commanded max |τ|/τ̄ per
   tick.
2. ``push``: the paper's push trial (Sec. VII-A, Fig. 7), a horizontal 30 N push on the base
   (ramp 1 s, hold 5 s, ramp down 1 s), once standing (``script=()``) and once on the prongs
   (lowered at 1 s, push at 7 s) -> ``trial_push_fig7.png``: torso displacement along x [mm],
   push force [N] and the measured left-front knee (LF_KFE) torque [N·m] on a common time axis
   aligned at the push start. The hold window's figures: peak |τ_LF_KFE|, their ratio, the
   effective compliance (Δx / F, mm/N) and the torque amplification (Δτ_LF_KFE / F, N·m/N).
"""

from __future__ import annotations

import argparse
import datetime
import logging
import os
import platform
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from deploy.runtime import RobotRuntime, RuntimeConfig  # noqa: E402
from deploy.tick import TickRecord  # noqa: E402
from hal.description import RobotDescription, load_description  # noqa: E402
from hal.sim.bank import BankConfig, PushProfile, SimBank  # noqa: E402
from tools.bench_common import (  # noqa: E402
    OUT,
    check_out_dir,
    check_robot,
    fmt_yardstick,
    loadavg,
    write_json_line,
    yardstick,
)
from wbc.phases import Phase, Request  # noqa: E402
from wbc.script import ScriptStep  # noqa: E402

FloatArray = npt.NDArray[np.float64]
log = logging.getLogger("trial_plots")

RATE_HZ = 400.0
KNEE = "LF_KFE"
"""The joint of the paper's Fig. 7 (left-front knee)."""
FULL_TRIAL_S = 45.0
"""Bound of the full trial's controller time [s] (it ends when the script is done)."""
PHASE_COLOURS = {
    Phase.STAND.value: "#e8e8e8",
    Phase.LOWER_TO_PRONGS.value: "#cfe2f3",
    Phase.ON_PRONGS.value: "#d9ead3",
    Phase.FREE_FRONT_LEGS.value: "#fff2cc",
    Phase.PLACE_FEET.value: "#f4cccc",
    Phase.LEAN_FREE_LEFT_LEGS.value: "#ead1dc",
    Phase.RISE.value: "#d0e0e3",
}
STAND_COLOUR, PRONG_COLOUR = "tab:blue", "tab:red"
"""The paper's Fig. 7 colours: without prongs blue, with prongs red."""


# --------------------------------------------------------------------------------------------
# Runs


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.

    Attributes:
        name: Label of the run.
        seconds: Controller time bound [s]; a script's end step (``request=None``) ends the run
            earlier.
        script: Trial script (None: the default script; empty: stand only).
        push: Push on the base, or None.
    """

    name: str
    seconds: float
    script: tuple[ScriptStep, ...] | None
    push: PushProfile | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.seconds) and self.seconds > 0.0):
            raise ValueError(f"seconds: must be a finite time > 0 s, got {self.seconds!r}")


@dataclass
class TrialRecord:
    """Per-tick record of a closed-loop run (ground truth from the sim, commands from the trial).

    Attributes:
        spec: What was run.
        t_s: Sim time of the tick's state [s] (the push profile's clock).
        phase: Controller phase after the tick's phase stage.
        base_pos_m: Base position, world [m], ground truth (N, 3).
        foot_clearance_m: Lowest point of each foot sphere above the floor, world z [m].
        prong_clearance_m: Lowest point of each prong tip above the floor, world z [m].
        knee_tau_Nm: LF_KFE torque as measured by the actuator and sent over CAN [N·m].
        tau_ratio_cmd: Commanded max_j |τ_j| / τ̄_j of the tick (nan on the safe path).
        push_N: Push force on the base, world [N] (N, 3).
        prong_force_x_N: Sum of the ground's x-force on the prongs, world [N] (ground truth).
        foot_force_x_N: Sum of the ground's x-force on the feet, world [N] (ground truth).
        summary: The runtime's summary (:meth:`RobotRuntime.stop`).
        counters: The bank's counters at the end (cone violations, saturation...).
        wall_s: Wall time of the loop [s].
    """

    spec: RunSpec
    t_s: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    base_pos_m: list[FloatArray] = field(default_factory=list)
    foot_clearance_m: dict[str, list[float]] = field(default_factory=dict)
    prong_clearance_m: dict[str, list[float]] = field(default_factory=dict)
    knee_tau_Nm: list[float] = field(default_factory=list)
    tau_ratio_cmd: list[float] = field(default_factory=list)
    push_N: list[FloatArray] = field(default_factory=list)
    prong_force_x_N: list[float] = field(default_factory=list)
    foot_force_x_N: list[float] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    counters: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0

    def arrays(self) -> dict[str, FloatArray]:
        """The numeric columns as numpy arrays."""
        return {"t_s": np.asarray(self.t_s), "base_pos_m": np.asarray(self.base_pos_m),
                "knee_tau_Nm": np.asarray(self.knee_tau_Nm),
                "tau_ratio_cmd": np.asarray(self.tau_ratio_cmd),
                "push_N": np.asarray(self.push_N),
                "prong_force_x_N": np.asarray(self.prong_force_x_N),
                "foot_force_x_N": np.asarray(self.foot_force_x_N)}


class _Truth:
    """The sim's ground truth of one tick, read while the bank waits for this tick's commands."""

    def __init__(self, bank: SimBank, desc: RobotDescription) -> None:
        self.bank = bank
        self.feet = bank.index.foot_contact_site_ids
        self.prongs = bank.index.prong_site_ids
        self.r_foot = desc.foot_radius_m
        self.prong_r = {p.name: p.tip_radius_m for p in desc.prongs}

    def __call__(self, tick: int, t_s: float) -> dict[str, Any]:
        bank = self.bank
        site = bank.data.site_xpos
        forces = bank.contact_forces()
        return {
            "t_s": float(bank.t_s),
            "base_pos_m": bank.q_pin()[:3].copy(),
            "feet": {f: float(site[s][2]) - self.r_foot for f, s in self.feet.items()},
            "prongs": {p: float(site[s][2]) - self.prong_r[p] for p, s in self.prongs.items()},
            "push_N": bank.push_force_N().copy(),
            "prong_force_x_N": float(sum(forces[p][0] for p in self.prongs)),
            "foot_force_x_N": float(sum(forces[f][0] for f in self.feet)),
        }


def run_closed_loop(desc: RobotDescription, spec: RunSpec) -> TrialRecord:
    """Run ``spec`` with the robot runtime over the sim bank in lockstep; record every tick."""
    cfg = RuntimeConfig(robot=str(desc.source), script=spec.script,
                        bank=BankConfig(push=spec.push), rate_hz=RATE_HZ, suf_rate_hz=0.0,
                        silence_timeout_s=1.0)
    rt = RobotRuntime(cfg, desc)
    rec = TrialRecord(spec)
    knee = desc.joint_index(KNEE)
    tau_max = desc.tau_max_Nm

    def on_record(r: TickRecord) -> None:
        truth = r.truth
        assert isinstance(truth, dict)
        rec.t_s.append(truth["t_s"])
        rec.base_pos_m.append(truth["base_pos_m"])
        for f, z in truth["feet"].items():
            rec.foot_clearance_m.setdefault(f, []).append(z)
        for p, z in truth["prongs"].items():
            rec.prong_clearance_m.setdefault(p, []).append(z)
        rec.push_N.append(truth["push_N"])
        rec.prong_force_x_N.append(truth["prong_force_x_N"])
        rec.foot_force_x_N.append(truth["foot_force_x_N"])
        rec.knee_tau_Nm.append(float(r.state.tau[knee]))  # measured, as sent over CAN
        out = r.wbc
        rec.tau_ratio_cmd.append(float(np.max(np.abs(out.tau_Nm) / tau_max))
                                 if out is not None and not r.safe_path else float("nan"))
        rec.phase.append(r.phase)

    try:
        rt.start()
        bank = rt.sim_bank
        if bank is None:
            raise RuntimeError("the runtime did not start an in-process sim bank")
        rt.run(spec.seconds, on_record=on_record, truth=_Truth(bank, desc))
        rec.counters = bank.counters.as_dict()
    finally:
        rec.summary = rt.stop()
    rec.wall_s = float(rec.summary.get("wall_s") or 0.0)
    return rec


# --------------------------------------------------------------------------------------------
# Figures of merit


def sig(x: float, digits: int = 4) -> float:
    """``x`` rounded to ``digits`` significant digits (JSON-friendly, keeps small values)."""
    return float(f"{x:.{digits}g}")


def phase_spans(rec: TrialRecord) -> list[tuple[str, float, float]]:
    """Contiguous phases as (phase, start, end) in sim time [s]."""
    spans: list[tuple[str, float, float]] = []
    for ph, t in zip(rec.phase, rec.t_s, strict=True):
        if spans and spans[-1][0] == ph:
            spans[-1] = (ph, spans[-1][1], t)
        else:
            if spans:
                spans[-1] = (spans[-1][0], spans[-1][1], t)
            spans.append((ph, t, t))
    return spans


def full_figures(rec: TrialRecord) -> dict[str, Any]:
    """Numbers of the full trial: phase times, heights, torque ratio, counters."""
    a = rec.arrays()
    z = a["base_pos_m"][:, 2] if len(rec.t_s) else np.zeros(1)
    ratio = a["tau_ratio_cmd"]
    s = rec.summary
    lifted = {}
    for phase, feet in ((Phase.FREE_FRONT_LEGS.value, ("LF_FOOT", "RF_FOOT")),
                        (Phase.LEAN_FREE_LEFT_LEGS.value, ("LF_FOOT", "LH_FOOT"))):
        mask = np.array([p == phase for p in rec.phase], dtype=bool)
        if mask.any():
            lifted[phase] = {f: round(float(np.max(np.asarray(rec.foot_clearance_m[f])[mask])), 4)
                             for f in feet}
    on = np.array([p == Phase.ON_PRONGS.value for p in rec.phase], dtype=bool)
    return {
        "sim_s": round(float(rec.t_s[-1]) if rec.t_s else 0.0, 3),
        "wall_s": round(rec.wall_s, 2),
        "phases": [{"phase": p, "start_s": round(t0, 3), "end_s": round(t1, 3)}
                   for p, t0, t1 in phase_spans(rec)],
        "trial_finished": s.get("trial_finished"),
        "controller_fault": s.get("controller_fault"),
        "max_abs_tau_ratio_cmd": round(float(np.nanmax(ratio)), 4) if ratio.size else None,
        "base_height_m": {"min": round(float(z.min()), 4), "max": round(float(z.max()), 4),
                          "last": round(float(z[-1]), 4),
                          "median_on_prongs": (round(float(np.median(z[on])), 4)
                                               if on.any() else None)},
        "max_foot_clearance_m": lifted,
        "bank": {k: rec.counters.get(k) for k in ("cone_violations", "other_contacts",
                                                  "saturated_periods", "lockstep_timeouts")},
    }


def push_figures(rec: TrialRecord, push: PushProfile) -> dict[str, Any]:
    """The paper's Fig. 7 quantities of one push run.

    Baseline: the mean over the 0.5 s before the push starts. Hold window: the push at its peak,
    ``[start + ramp, start + ramp + hold]``. Displacement along x [mm] of the base (ground
    truth); knee torque: LF_KFE as measured by the actuator [N·m].

    Returns:
        ``peak_knee_tau_Nm`` (max |τ| in the hold), ``knee_tau_before_Nm``,
        ``knee_tau_hold_mean_Nm``, ``knee_delta_Nm`` (hold mean − baseline),
        ``torque_amplification_NmPerN`` (|knee_delta| / F), ``knee_dev_peak_Nm`` (max
        |τ − baseline| in the hold), ``torque_amplification_peak_NmPerN`` (that / F),
        ``disp_x_hold_mean_mm``,
        ``disp_x_peak_mm`` (max |Δx| in the hold), ``compliance_mm_per_N`` (mean Δx / F),
        ``disp_after_release_mm`` (|Δx| at the end of the run), ``force_N``, ``phase_at_push``,
        ``prong_force_x_hold_mean_N`` / ``foot_force_x_hold_mean_N`` (the ground's x-force on
        the prongs / feet in the hold, ground truth: who carries the push).
    """
    a = rec.arrays()
    t = a["t_s"]
    if t.size == 0 or t[-1] < push.start_s + push.ramp_s:
        raise ValueError(f"run {rec.spec.name!r}: it ended at {t[-1] if t.size else 0:.2f} s, "
                         f"before the push's hold ({push.start_s + push.ramp_s:.2f} s)")
    f_peak = float(np.linalg.norm(push.force_N))
    before = (t >= push.start_s - 0.5) & (t < push.start_s)
    if not before.any():
        before = t < push.start_s
    h0, h1 = push.start_s + push.ramp_s, push.start_s + push.ramp_s + push.hold_s
    hold = (t >= h0) & (t <= h1)
    x = a["base_pos_m"][:, 0]
    knee = a["knee_tau_Nm"]
    x0 = float(x[before].mean())
    k0 = float(knee[before].mean())
    dx_mm = (x - x0) * 1e3
    k_hold = float(knee[hold].mean())
    i_push = int(np.searchsorted(t, push.start_s))
    return {
        "force_N": f_peak,
        "phase_at_push": rec.phase[min(i_push, len(rec.phase) - 1)],
        "peak_knee_tau_Nm": round(float(np.abs(knee[hold]).max()), 3),
        "knee_tau_before_Nm": round(k0, 3),
        "knee_tau_hold_mean_Nm": round(k_hold, 3),
        "knee_delta_Nm": round(k_hold - k0, 3),
        "torque_amplification_NmPerN": sig(abs(k_hold - k0) / f_peak),
        "knee_dev_peak_Nm": round(float(np.abs(knee[hold] - k0).max()), 3),
        "torque_amplification_peak_NmPerN": sig(float(np.abs(knee[hold] - k0).max()) / f_peak),
        "disp_x_hold_mean_mm": round(float(dx_mm[hold].mean()), 3),
        "disp_x_peak_mm": round(float(np.abs(dx_mm[hold]).max()), 3),
        "compliance_mm_per_N": sig(float(dx_mm[hold].mean()) / f_peak),
        "prong_force_x_hold_mean_N": round(float(a["prong_force_x_N"][hold].mean()), 3),
        "foot_force_x_hold_mean_N": round(float(a["foot_force_x_N"][hold].mean()), 3),
        "disp_after_release_mm": (round(float(abs(dx_mm[-1])), 3)
                                  if t[-1] >= push.end_s else None),
        "max_abs_tau_ratio_cmd": round(float(np.nanmax(a["tau_ratio_cmd"])), 4),
        "controller_fault": rec.summary.get("controller_fault"),
        "bank": {k: rec.counters.get(k) for k in ("cone_violations", "other_contacts",
                                                  "saturated_periods")},
        "sim_s": round(float(t[-1]), 3),
        "wall_s": round(rec.wall_s, 2),
    }


def compare_push(stand: dict[str, Any], prongs: dict[str, Any]) -> dict[str, Any]:
    """Prongs vs standing: the ratios the paper's Fig. 7 discussion compares."""
    def ratio(key: str) -> float | None:
        den = stand[key]
        return None if den == 0 else sig(prongs[key] / den)

    return {"peak_knee_tau_ratio": ratio("peak_knee_tau_Nm"),
            "torque_amplification_ratio": ratio("torque_amplification_NmPerN"),
            "compliance_ratio": ratio("compliance_mm_per_N"),
            "knee_torque_lower_on_prongs": prongs["peak_knee_tau_Nm"] < stand["peak_knee_tau_Nm"],
            "torso_stiffer_on_prongs": (abs(prongs["compliance_mm_per_N"])
                                        < abs(stand["compliance_mm_per_N"]))}


# --------------------------------------------------------------------------------------------
# Plots


def _bands(ax: Any, spans: Sequence[tuple[str, float, float]], label: bool) -> None:
    seen: set[str] = set()
    for ph, t0, t1 in spans:
        ax.axvspan(t0, t1, color=PHASE_COLOURS.get(ph, "#ffffff"), lw=0,
                   label=ph if label and ph not in seen else None, zorder=0)
        seen.add(ph)


def plot_phases(rec: TrialRecord, path: Path) -> Path:
    """Base height, foot and prong-tip clearances and commanded |τ|/τ̄ with the phase bands."""
    a = rec.arrays()
    t = a["t_s"]
    spans = phase_spans(rec)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [1.0, 1.3, 0.9]})
    ax = axes[0]
    _bands(ax, spans, label=True)
    ax.plot(t, a["base_pos_m"][:, 2], "k", lw=1.2, label="base height")
    ax.set_ylabel("base z [m]")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.96), ncol=4,
               fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    _bands(ax, spans, label=False)
    for f, zs in rec.foot_clearance_m.items():
        ax.plot(t, np.asarray(zs) * 1e2, lw=1.1, label=f)
    for p, zs in rec.prong_clearance_m.items():
        ax.plot(t, np.asarray(zs) * 1e2, "--", lw=0.9, label=f"{p} tip")
    ax.set_ylabel("clearance above floor [cm]")
    ax.legend(loc="center right", ncol=2, fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[2]
    _bands(ax, spans, label=False)
    ax.plot(t, a["tau_ratio_cmd"], "tab:purple", lw=0.8)
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(r"commanded max $|\tau|/\bar\tau$")
    ax.set_xlabel("sim time [s]")
    ax.grid(alpha=0.3)
    fig.suptitle("Prong trial closed over CAN (sim bank, lockstep, 400 Hz): ground truth",
                 y=0.99)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.925))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_push(stand: TrialRecord, prongs: TrialRecord, path: Path, pre_s: float = 1.0
              ) -> Path:
    """The paper's Fig. 7: torso displacement x, push force and LF_KFE torque, both runs."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for rec, colour, label in ((stand, STAND_COLOUR, "without prongs (standing)"),
                               (prongs, PRONG_COLOUR, "with prongs")):
        push = rec.spec.push
        if push is None:
            raise ValueError(f"run {rec.spec.name!r}: no push profile")
        a = rec.arrays()
        t = a["t_s"] - push.start_s
        keep = t >= -pre_s
        before = (t >= -0.5) & (t < 0.0)
        x0 = a["base_pos_m"][before, 0].mean() if before.any() else a["base_pos_m"][0, 0]
        axes[0].plot(t[keep], (a["base_pos_m"][keep, 0] - x0) * 1e3, color=colour, label=label)
        axes[1].plot(t[keep], a["push_N"][keep, 0], color=colour, label=label)
        axes[2].plot(t[keep], a["knee_tau_Nm"][keep], color=colour, lw=0.9, label=label)
        h0 = push.ramp_s
        for ax in axes:
            ax.axvspan(h0, h0 + push.hold_s, color="0.92", lw=0, zorder=0)
    axes[0].set_ylabel("torso displacement x [mm]")
    axes[1].set_ylabel("push force x [N]")
    axes[2].set_ylabel(f"{KNEE} torque [N·m]")
    axes[2].set_xlabel("time since push start [s] (grey: hold at peak force)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=9)
    fig.suptitle("Push on the base, with and without prongs (sim; cf. paper Fig. 7)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# Entry point


@dataclass(frozen=True)
class Options:
    """What :func:`main` runs.

    Attributes:
        out_dir: Directory of the figures (created).
        quick: Short runs (tests): the full trial stops after the lowering has begun, the
            pushes are short.
        robot: Robot description name or TOML path.
        skip_full: Do not run the full trial.
        skip_push: Do not run the push trials.
    """

    out_dir: Path = OUT / "trial_plots"
    quick: bool = False
    robot: str = "anymal_b"
    skip_full: bool = False
    skip_push: bool = False


def push_specs(quick: bool) -> tuple[RunSpec, RunSpec]:
    """The standing and on-prongs push runs (the paper's profile unless ``quick``)."""
    force = (30.0, 0.0, 0.0)
    if quick:
        sp = PushProfile(force_N=force, start_s=0.5, ramp_s=0.25, hold_s=0.5)
        pp = PushProfile(force_N=force, start_s=4.5, ramp_s=0.25, hold_s=0.5)
        lower_s = 0.5
        after = 0.25
    else:
        sp = PushProfile(force_N=force, start_s=2.0, ramp_s=1.0, hold_s=5.0)
        pp = PushProfile(force_N=force, start_s=7.0, ramp_s=1.0, hold_s=5.0)
        lower_s = 1.0
        after = 2.0
    stand = RunSpec("standing", sp.end_s + after, script=(), push=sp)
    prongs = RunSpec("prongs", pp.end_s + after,
                     script=(ScriptStep(Phase.STAND, lower_s, Request.LOWER),), push=pp)
    return stand, prongs


def main(opts: Options) -> dict[str, Any]:
    """Run the trials, write the figures, return the numbers (JSON-able)."""
    desc = load_description(opts.robot)
    out: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "loadavg": loadavg(),
                    "yardstick": yardstick()},
        "quick": opts.quick, "rate_hz": RATE_HZ, "figures": {},
    }
    if not opts.skip_full:
        spec = RunSpec("full", 3.0 if opts.quick else FULL_TRIAL_S, script=None)
        log.info("full trial: up to %.0f s of sim", spec.seconds)
        rec = run_closed_loop(desc, spec)
        out["full"] = full_figures(rec)
        out["figures"]["trial_phases"] = str(plot_phases(rec, opts.out_dir / "trial_phases.png"))
    if not opts.skip_push:
        s_spec, p_spec = push_specs(opts.quick)
        log.info("push standing: %.1f s of sim", s_spec.seconds)
        stand = run_closed_loop(desc, s_spec)
        log.info("push on prongs: %.1f s of sim", p_spec.seconds)
        prongs = run_closed_loop(desc, p_spec)
        assert s_spec.push is not None and p_spec.push is not None
        fs, fp = push_figures(stand, s_spec.push), push_figures(prongs, p_spec.push)
        out["push"] = {
            "profile": {"force_N": list(s_spec.push.force_N), "ramp_s": s_spec.push.ramp_s,
                        "hold_s": s_spec.push.hold_s,
                        "start_s": {"standing": s_spec.push.start_s,
                                    "prongs": p_spec.push.start_s}},
            "standing": fs, "prongs": fp, "compare": compare_push(fs, fp)}
        out["figures"]["trial_push_fig7"] = str(
            plot_push(stand, prongs, opts.out_dir / "trial_push_fig7.png"))
    return out


def print_report(res: dict[str, Any]) -> None:
    """Human-readable figures."""
    print(f"trial plots, {res['date']}, {res['machine']['platform']}, "
          f"load {res['machine']['loadavg'][0]:.2f}{' (quick)' if res['quick'] else ''}")
    print(f"  {fmt_yardstick(res['machine']['yardstick'])} (wall times compare through it)")
    if "full" in res:
        f = res["full"]
        print(f"full trial: {f['sim_s']:.1f} s sim in {f['wall_s']:.0f} s wall, finished "
              f"{f['trial_finished']}, fault {f['controller_fault']}, max |τ|/τ̄ "
              f"{f['max_abs_tau_ratio_cmd']}, bank {f['bank']}")
        for p in f["phases"]:
            print(f"  {p['start_s']:7.2f} - {p['end_s']:7.2f} s  {p['phase']}")
        print(f"  base height {f['base_height_m']}; foot clearance {f['max_foot_clearance_m']}")
    if "push" in res:
        print(f"push {res['push']['profile']}")
        for k in ("standing", "prongs"):
            p = res["push"][k]
            print(f"  {k:9s} peak |τ_{KNEE}| {p['peak_knee_tau_Nm']:.2f} N·m, Δτ "
                  f"{p['knee_delta_Nm']:+.2f} N·m ({p['torque_amplification_NmPerN']:.3g} N·m/N),"
                  f" Δx {p['disp_x_hold_mean_mm']:+.2f} mm ({p['compliance_mm_per_N']:.3g} "
                  f"mm/N), after release {p['disp_after_release_mm']} mm, ground x-force "
                  f"prongs {p['prong_force_x_hold_mean_N']:+.1f} N / feet "
                  f"{p['foot_force_x_hold_mean_N']:+.1f} N, phase {p['phase_at_push']}")
        print(f"  compare {res['push']['compare']}")
    for k, v in res["figures"].items():
        print(f"figure {k}: {v}")


def parse_args(argv: list[str] | None = None) -> tuple[Options, bool]:
    """Command-line arguments -> (options, json output)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", "--out-dir", dest="out_dir", type=Path, default=Options.out_dir,
                   help=f"figure directory (default {Options.out_dir.relative_to(REPO)}/; "
                        f"docs/figures for the figures of docs/trials.md)")
    p.add_argument("--quick", action="store_true", help="short runs (tests)")
    p.add_argument("--robot", default="anymal_b")
    p.add_argument("--only", choices=("full", "push"), default=None, help="run one part only")
    p.add_argument("--json", action="store_true", help="figures as JSON on the last line")
    p.add_argument("-v", "--verbose", action="store_true")
    a = p.parse_args(argv)
    check_robot(p, a.robot)
    check_out_dir(p, a.out_dir)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return Options(out_dir=a.out_dir, quick=a.quick, robot=a.robot,
                   skip_full=a.only == "push", skip_push=a.only == "full"), a.json


def cli(argv: list[str] | None = None) -> int:
    """Parse, run, print."""
    opts, as_json = parse_args(argv)
    res = main(opts)
    print_report(res)
    if as_json:
        write_json_line(res)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
