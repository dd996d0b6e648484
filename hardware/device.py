"""The device interface of the hardware-in-the-loop adapter (what every backend implements).

A backend moves raw values only: it reads one :class:`Sample` (the encoder's counter
register, the device's status bits and clock, its sample number, and which command was
in force at that sample) and writes one command (a DAC code and the amplifier enable).
Scaling, the velocity observer, limits, timing and the safe state are done once, for
every backend, by :class:`hardware.adapter.BallScrewRig`. The backends are in
:mod:`hardware.backends` (DCP over UDP or serial) and :mod:`hardware.vendors` (a
package, one module per vendor); the rig's own DCP variables and .dcpx are in
:mod:`hardware.rig`.
"""
from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass

from orchestrator.cosim.errors import CosimError

__all__ = ["Sample", "RigStatus", "RigBackend", "RigTimeout", "RigFault"]


class RigStatus(enum.IntFlag):
    """Bits of the rig's ``status`` (a sample's, and the DCP rig's uint16 output)."""

    WATCHDOG_TRIPPED = 1 << 0   # the device's watchdog forced 0 V (no command in time)
    LIMIT = 1 << 1              # a position limit switch is active
    AMPLIFIER_ENABLED = 1 << 2  # the amplifier enable line is on
    FAULT = 1 << 3              # the amplifier or the rig reports a fault


@dataclass(frozen=True)
class Sample:
    """One sample of the device, as it came."""

    sample: int        # the device's sample counter (wraps at 2**32)
    register: int      # the encoder's counter register (unsigned, wraps)
    status: int        # RigStatus bits
    rig_time_ns: int   # the device's clock at the sampling instant
    applied_for: int   # the sample number the command in force at this sample answered
    arrival_ns: int    # time.monotonic_ns() when the host had it


class RigTimeout(CosimError):
    """The rig stopped answering (no sample within the timeout)."""


class RigFault(CosimError):
    """The rig reported a fault (an error state, a limit switch, its watchdog)."""


class RigBackend(ABC):
    """A device that samples an encoder and drives a DAC on its own (or a host) clock."""

    url: str
    period: float  # s, the sample period
    owns_clock: bool  # True: the device's clock paces samples (host jitter moves nothing)

    @abstractmethod
    def open(self, period: float, timeout: float) -> None:
        """Connect and configure the sample period; the clock does not run yet. The
        device stays in its safe state (0 V, amplifier off) until the first command."""

    @abstractmethod
    def start(self, timeout: float) -> Sample:
        """Start the sample clock; returns the newest sample (older ones are dropped)."""

    @abstractmethod
    def read(self, timeout: float) -> Sample:
        """The next sample, oldest first; RigTimeout when none comes within timeout."""

    def read_latest(self, timeout: float) -> tuple[Sample, int]:
        """The newest sample (waiting for one if none is queued) and how many older
        ones were skipped (for the hold overrun policy)."""
        sample, skipped = self.read(timeout), 0
        while self.pending():
            sample, skipped = self.read(0.0), skipped + 1
        return sample, skipped

    def pending(self) -> int:
        """Samples received and not read yet."""
        return 0

    @abstractmethod
    def write(self, dac_code: int, enable: bool, for_sample: int) -> None:
        """Send one command: the DAC code and the amplifier enable, answering for_sample."""

    @abstractmethod
    def safe(self) -> None:
        """0 V and the amplifier disabled, best effort: must not raise."""

    @abstractmethod
    def close(self) -> None:
        """Disconnect (after :meth:`safe`); must not raise; safe to call twice."""
