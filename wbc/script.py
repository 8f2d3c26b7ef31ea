"""Trial scripts as data: which phase request to issue when.

A script is a tuple of :class:`ScriptStep`: once the phase is ``when`` and has lasted
``after_s``, the step's request is issued (``request=None`` ends the trial). A refused request
(e.g. a blend still running) is retried on the next tick. :class:`ScriptRunner` walks a script;
the runtime's tick calls it in its phase stage.
"""

from __future__ import annotations

from dataclasses import dataclass

from wbc.phases import Phase, PhaseConfig, Request


@dataclass(frozen=True)
class ScriptStep:
    """Issue ``request`` once the phase is ``when`` and has lasted ``after_s`` [s].

    ``request=None`` marks the end of the trial.
    """

    when: Phase
    after_s: float
    request: Request | None


def default_script(cfg: PhaseConfig) -> tuple[ScriptStep, ...]:
    """The paper's trial (times include the blends and lifts).

    Stand, lower, free the front legs 5 s, put them down, lean right and free the left legs
    3 s, put them down, rise, stand.
    """
    lift = cfg.blend_s + cfg.lift_duration_s
    return (
        ScriptStep(Phase.STAND, 2.0, Request.LOWER),
        ScriptStep(Phase.ON_PRONGS, 1.0, Request.FREE_FRONT_LEGS),
        ScriptStep(Phase.FREE_FRONT_LEGS, lift + 5.0, Request.PLACE_FEET),
        ScriptStep(Phase.ON_PRONGS, 1.0, Request.LEAN_LIFT_LEFT),
        ScriptStep(Phase.LEAN_FREE_LEFT_LEGS, cfg.lean_duration_s + lift + 3.0,
                   Request.PLACE_FEET),
        ScriptStep(Phase.ON_PRONGS, 1.0, Request.RISE),
        ScriptStep(Phase.STAND, 2.0, None),
    )


TRIALS = ("full", "stand", "prongs")
"""Named scripts of :func:`named_script`."""


def named_script(name: str, cfg: PhaseConfig) -> tuple[ScriptStep, ...]:
    """The script called ``name``.

    ``full``: the paper's trial; ``stand``: no requests (operator only); ``prongs``: lower
    after 2 s and stay on the prongs.
    """
    if name == "full":
        return default_script(cfg)
    if name == "stand":
        return ()
    if name == "prongs":
        return (ScriptStep(Phase.STAND, 2.0, Request.LOWER),)
    raise ValueError(f"unknown trial {name!r} (one of {', '.join(TRIALS)})")


class ScriptRunner:
    """The remaining steps of a script and whether it has finished."""

    def __init__(self, script: tuple[ScriptStep, ...]) -> None:
        self.steps = list(script)
        self.finished = False
        self.finished_at_s: float | None = None

    def due(self, phase: Phase, phase_since_s: float, t_s: float) -> ScriptStep | None:
        """The step due at controller time ``t_s`` [s], or None.

        ``phase`` is the current phase, entered at ``phase_since_s`` [s].
        """
        if self.finished or not self.steps:
            return None
        step = self.steps[0]
        if phase is step.when and t_s - phase_since_s >= step.after_s:
            return step
        return None

    def done(self, step: ScriptStep, t_s: float) -> None:
        """``step`` was accepted (or ended the trial at ``t_s`` [s])."""
        self.steps.remove(step)
        if step.request is None:
            self.finished = True
            self.finished_at_s = t_s

    def skip_phase(self, phase: Phase) -> None:
        """Drop the steps waiting in ``phase`` (the supervisor forced the robot out of it)."""
        self.steps = [s for s in self.steps if s.when is not phase]
