"""Shared pieces of the closed-loop tests (the in-process sim bank lives in hal.sim.inprocess)."""

from hal.sim.inprocess import BankThread, sim_bank_thread

__all__ = ["BankThread", "sim_bank_thread"]
