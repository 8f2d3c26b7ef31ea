"""Operator commands: Zenoh queries from the operator CLI to the robot's command queryable.

The robot's telemetry process runs a :class:`~deploy.telemetry.command_server.CommandServer`
that forwards each command to the robot process, whose handler (phase logic and supervisor)
decides; ``python -m tools.operator <command>`` sends one query and prints the reply. The
commands are :data:`deploy.telemetry.operator_protocol.COMMANDS`. Who may command is decided
by Zenoh authentication (usrpwd or mTLS) and access control (deploy/zenoh/robot.json5), before
a query reaches the server.
"""
