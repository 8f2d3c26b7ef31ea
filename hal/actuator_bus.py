"""What a control tick needs of the actuators: the HAL-owned seam between hal and its users.

:class:`hal.driver.ActuatorDriver` implements it over CAN (SocketCAN, python-can ``virtual`` or
``udp_multicast``, talking to the robot or to the sim bank); :class:`FakeActuatorBus` implements
it in memory, for unit tests of code that only needs the seam (as python-can's ``virtual`` bus
stands in for a CAN interface).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hal.types import ImuSample, JointCommand, JointMode, JointState


class ActuatorBus(Protocol):
    """Receive the actuators' state, send their commands."""

    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        """Drain the buses; wait up to ``timeout_s`` [s] for the actuators' answers."""
        ...

    def send(self, cmd: JointCommand) -> None:
        """Send one command per actuator (pinocchio joint order)."""
        ...

    def enable(self, timeout_s: float = 1.0) -> None:
        """Switch every actuator on; wait up to ``timeout_s`` [s] for their confirmation."""
        ...

    def send_stop(self) -> None:
        """Leave every actuator in damping (the last commands of a run)."""
        ...


class FakeActuatorBus:
    """Twelve ideal actuators in memory: a PVT command's torque is applied at once.

    The joint state follows the command: position mode moves the joint to ``q_ref`` and
    measures ``kp·(q_ref - q) + tau_ff``; damping and off hold the joint with zero torque.
    ``age_s`` and ``missed`` stay 0 (every command is answered). Units as in
    :class:`hal.types.JointState` (rad, rad/s, N·m).

    Args:
        n_joints: Number of actuators.
        q0_rad: Initial joint positions (default zeros).
    """

    def __init__(self, n_joints: int, q0_rad: np.ndarray | None = None) -> None:
        self.state = JointState.empty(n_joints)
        if q0_rad is not None:
            self.state.q[:] = q0_rad
        self.state.age_s[:] = 0.0
        self.state.missed[:] = 0
        self.imu = ImuSample(stamp_s=0.0, counter=0)
        self.sent: list[JointCommand] = []
        """Every command sent, in order."""
        self.enabled = False

    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        """The state after the last command (never waits)."""
        return self.state, self.imu

    def enable(self, timeout_s: float = 1.0) -> None:
        """Nothing to switch on."""
        self.enabled = True

    def send_stop(self) -> None:
        """Damping on every joint."""
        self.send(JointCommand.damping(self.state.q.shape[0]))

    def send(self, cmd: JointCommand) -> None:
        """Apply ``cmd`` ideally (see the class docstring)."""
        if cmd.n != self.state.q.shape[0]:
            raise ValueError(f"command for {cmd.n} joints, bus has {self.state.q.shape[0]}")
        self.sent.append(cmd.copy())
        pvt = cmd.mode == int(JointMode.PVT)
        tau = np.where(pvt, cmd.kp * (cmd.q_ref - self.state.q) + cmd.tau_ff, 0.0)
        self.state.tau[:] = tau
        self.state.q[:] = np.where(pvt, cmd.q_ref, self.state.q)
        self.state.dq[:] = np.where(pvt, cmd.dq_ref, 0.0)
        self.imu.counter += 1


class ReplayActuatorBus:
    """Recorded readings played back, one per receive; commands are kept, not applied.

    For replaying a recorded run through the whole tick without bus I/O (benchmarks): the
    readings are ``(state, imu)`` pairs in tick order; past the end the last one repeats.
    """

    def __init__(self, readings: list[tuple[JointState, ImuSample]]) -> None:
        if not readings:
            raise ValueError("no readings to replay")
        self.readings = readings
        self.index = 0
        self.sent = 0
        self.enabled = False

    def receive(self, timeout_s: float = 0.0) -> tuple[JointState, ImuSample]:
        """The next recorded reading."""
        st, imu = self.readings[min(self.index, len(self.readings) - 1)]
        self.index += 1
        return st, imu

    def send(self, cmd: JointCommand) -> None:
        """Count the command."""
        self.sent += 1

    def enable(self, timeout_s: float = 1.0) -> None:
        """Nothing to switch on."""
        self.enabled = True

    def send_stop(self) -> None:
        """Nothing to stop."""
