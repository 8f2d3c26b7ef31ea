"""The sim bank in a thread of this process, on in-process virtual CAN buses.

For tests, benchmarks and tools that close the loop in one process: the bank runs in its own
thread (lockstep keeps it deterministic); the caller gets the bank and the buses a driver
should use. Both are shut down, the thread joined and its error re-raised on exit.
"""

from __future__ import annotations

import contextlib
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can

from hal.description import RobotDescription
from hal.sim.bank import BankConfig, SimBank
from hal.transport import TransportConfig, close_buses, open_buses


@dataclass
class BankThread:
    """A running in-process bank: the bank, its thread and the buses for the driver."""

    bank: SimBank
    thread: threading.Thread
    driver_buses: dict[str, can.BusABC]


@contextlib.contextmanager
def bank_thread(bank: SimBank, name: str = "sim-bank") -> Iterator[threading.Thread]:
    """Run ``bank.run()`` in a thread; stop and join it on exit (its error re-raised)."""
    errors: list[BaseException] = []

    def run() -> None:
        try:
            bank.run()
        except BaseException as exc:  # re-raised below
            errors.append(exc)

    th = threading.Thread(target=run, name=name, daemon=True)
    th.start()
    try:
        yield th
    finally:
        bank.stop_event.set()
        th.join(timeout=10.0)
        if errors:
            raise errors[0]
        if th.is_alive():
            raise RuntimeError("sim bank thread did not stop within 10 s")


@contextlib.contextmanager
def sim_bank_thread(desc: RobotDescription, config: BankConfig | None = None
                    ) -> Iterator[BankThread]:
    """A SimBank in a thread on fresh virtual buses; yields it with the driver's buses."""
    cfg = TransportConfig("virtual", channel_prefix=f"t{uuid.uuid4().hex[:8]}-")
    bank_buses = open_buses(desc, cfg)
    driver_buses: dict[str, can.BusABC] = {}
    try:
        driver_buses = open_buses(desc, cfg)
        bank = SimBank(desc, bank_buses, config or BankConfig())
        with bank_thread(bank) as th:
            yield BankThread(bank, th, driver_buses)
    finally:
        close_buses(driver_buses)
        close_buses(bank_buses)
