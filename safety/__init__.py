"""prong safety: the supervisor and the SUF worker.

The supervisor watches limits, watchdogs, torque margins and the SUF, latches faults into
damping, and decides to lower the robot onto its prongs before it is pushed over.
"""
