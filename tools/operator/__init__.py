"""Operator commands: Zenoh queries from the operator CLI to a queryable in the robot process.

The robot process runs a :class:`~deploy.telemetry.command_server.CommandServer` with a
handler from the
entry point (phase logic and supervisor decide); ``python -m tools.operator <command>`` sends
one query and prints the reply. Who may command is decided by Zenoh authentication (usrpwd or
mTLS) and access control (deploy/zenoh/robot.json5), before a query reaches the server.
"""
