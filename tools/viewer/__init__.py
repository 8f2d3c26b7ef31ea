"""Telemetry viewer: subscribes to the robot's Zenoh telemetry and logs it to Rerun.

Run as ``python -m tools.viewer --connect tcp/127.0.0.1:7447 --rrd out.rrd`` (or ``--spawn``,
``--serve-web``). :func:`tools.viewer.app.main` is the entry point tests call.
"""
