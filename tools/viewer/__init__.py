"""Telemetry viewer: subscribes to the robot's Zenoh telemetry and logs it to Rerun.

Run as ``python -m tools.viewer --rrd out.rrd`` (or ``--spawn``, ``--serve-web``); it connects
to ``tcp/127.0.0.1:7447``, the robot's default listen endpoint, unless given ``--connect``.
:func:`tools.viewer.app.main` is the entry point tests call.
"""
