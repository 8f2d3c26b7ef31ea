"""Shared pieces of the closed-loop tests: a sim bank in a thread on in-process virtual buses."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import can

from hal.description import RobotDescription
from hal.sim.bank import BankConfig, SimBank
from hal.transport import TransportConfig, close_buses, open_buses


@dataclass
class BankThread:
    bank: SimBank
    thread: threading.Thread
    driver_buses: dict[str, can.BusABC]


@contextmanager
def sim_bank_thread(desc: RobotDescription, config: BankConfig, **bank_kwargs: object
                    ) -> Iterator[BankThread]:
    """Start a SimBank in a thread on fresh virtual buses; yield it with the driver's buses."""
    cfg = TransportConfig("virtual", channel_prefix=f"t{uuid.uuid4().hex[:8]}-")
    bank_buses = open_buses(desc, cfg)
    driver_buses = open_buses(desc, cfg)
    bank = SimBank(desc, bank_buses, config, **bank_kwargs)  # type: ignore[arg-type]
    errors: list[BaseException] = []

    def run() -> None:
        try:
            bank.run()
        except BaseException as exc:  # surfaced in the test below
            errors.append(exc)

    th = threading.Thread(target=run, name="sim-bank", daemon=True)
    th.start()
    try:
        yield BankThread(bank, th, driver_buses)
    finally:
        bank.stop_event.set()
        th.join(timeout=10)
        close_buses(driver_buses)
        close_buses(bank_buses)
        if errors:
            raise errors[0]
        assert not th.is_alive(), "sim bank thread did not stop"
