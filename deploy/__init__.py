"""The robot process.

The runtime that composes hal, wbc, safety and suf (:mod:`deploy.runtime`), its staged tick
(:mod:`deploy.tick`), the telemetry runtime (:mod:`deploy.telemetry`) and the ``run_robot``
entry point.
"""
