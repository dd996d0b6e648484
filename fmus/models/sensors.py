"""Actuator and encoder as on the rig: DAC quantization and saturation, encoder counts.

Actuator chain (paper Table 1 and 2):

    u [N.m] -> current u / k_t [A] -> voltage / k_amp [V] -> clamp to +-v_max
            -> n-bit bipolar DAC code -> delivered torque code * LSB * k_amp * k_t

The DAC is offset binary like the DR8330's: 2^n codes from -2^(n-1) to 2^(n-1) - 1,
one LSB = 2 v_max / 2^n volts, so full scale is -v_max .. v_max - 1 LSB (for 12 bits
and 10 V: 4.88 mV, i.e. 3.98 mN.m; 8.16 N.m). dac_bits = 0 makes the DAC ideal
(only the clamp stays).

Encoder: an incremental encoder with x4 decoding counts edges, delta = 2 pi /
counts_per_rev apart. The plant's zero angle is placed at the centre of count 0 (the
edges sit at (n + 1/2) delta), so count = floor(q / delta + 1/2) and the reading
count * delta has an error uniform in [-delta/2, delta/2) with no bias. (With edges at
n delta, the reading would sit delta/2 below the true position on average: 7.9e-5 rad
at 40000 counts/rev, as large as the tracking errors the benchmark compares.) The
counter register has
counter_bits bits and wraps; :class:`CounterUnwrapper` (shared with the hardware
adapter) turns successive register readings back into an unbounded count.
counts_per_rev = 0 makes the encoder ideal (the true position passes through).
"""
from __future__ import annotations

import dataclasses
import math

from .paper import COUNTER_BITS, COUNTS_PER_REV, DAC_BITS, K_AMP, K_T, V_MAX
from .errors import ParameterError
from .params import Params, param

__all__ = ["ActuatorParams", "Actuator", "EncoderParams", "Encoder", "CounterUnwrapper"]


@dataclasses.dataclass(frozen=True)
class ActuatorParams(Params):
    """Torque command to delivered torque: current amplifier and DAC."""

    k_t: float = param(K_T, "N.m/A", "torque constant", gt=0.0)
    k_amp: float = param(K_AMP, "A/V", "amplifier gain", gt=0.0)
    v_max: float = param(V_MAX, "V", "DAC range +-v_max", gt=0.0)
    dac_bits: int = param(DAC_BITS, "1", "DAC bits; 0 = ideal actuator (clamp only)", ge=0, le=32, integer=True)

    @property
    def torque_per_volt(self) -> float:
        return self.k_t * self.k_amp

    @property
    def u_max(self) -> float:
        """Torque at full-scale voltage, N.m."""
        return self.v_max * self.torque_per_volt

    @property
    def lsb_volts(self) -> float:
        """One DAC step in volts (0 for an ideal DAC)."""
        return 2.0 * self.v_max / 2**self.dac_bits if self.dac_bits else 0.0

    @property
    def lsb_torque(self) -> float:
        """One DAC step in N.m (0 for an ideal DAC)."""
        return self.lsb_volts * self.torque_per_volt

    @property
    def code_range(self) -> tuple[int, int]:
        """The DAC's lowest and highest code, -2^(n-1) .. 2^(n-1) - 1 ((0, 0) for an ideal DAC)."""
        return (-(2 ** (self.dac_bits - 1)), 2 ** (self.dac_bits - 1) - 1) if self.dac_bits else (0, 0)


class Actuator:
    """The DAC and amplifier: :meth:`apply` maps a torque command to the torque delivered."""

    def __init__(self, params: ActuatorParams = ActuatorParams()):
        self.params = params
        self._k = params.torque_per_volt
        self._v_max = params.v_max
        if params.dac_bits:
            self._lsb = params.lsb_volts
            self._code_min, self._code_max = params.code_range

    def code(self, u: float) -> int:
        """DAC code for torque command u (N.m); requires dac_bits > 0."""
        c = math.floor(u / self._k / self._lsb + 0.5)  # round half up, like a DAC driver
        return min(max(c, self._code_min), self._code_max)

    def volts(self, u: float) -> float:
        """Voltage at the amplifier input for torque command u."""
        if self.params.dac_bits:
            return self.code(u) * self._lsb
        return min(max(u / self._k, -self._v_max), self._v_max)

    def apply(self, u: float) -> float:
        """Torque delivered (N.m) for torque command u (N.m)."""
        return self.volts(u) * self._k


@dataclasses.dataclass(frozen=True)
class EncoderParams(Params):
    counts_per_rev: int = param(COUNTS_PER_REV, "1", "encoder counts/rev (x4); 0 = ideal q and q_dot",
                                ge=0, le=2**31, integer=True)
    counter_bits: int = param(COUNTER_BITS, "1", "encoder counter register width", ge=8, le=64, integer=True)

    def _check_relations(self) -> None:
        if self.counts_per_rev and self.counts_per_rev >= 2 ** (self.counter_bits - 1):
            raise ParameterError(
                f"EncoderParams.counter_bits = {self.counter_bits} cannot hold one revolution "
                f"({self.counts_per_rev} counts); use at least "
                f"{self.counts_per_rev.bit_length() + 1} bits"
            )

    @property
    def resolution(self) -> float:
        """Radians per count (0 for an ideal encoder)."""
        return 2.0 * math.pi / self.counts_per_rev if self.counts_per_rev else 0.0


class Encoder:
    """Quantizes a position into the wrapped counter register an encoder card reads."""

    def __init__(self, params: EncoderParams = EncoderParams()):
        self.params = params
        self._delta = params.resolution
        self._modulus = 1 << params.counter_bits

    def count(self, q: float) -> int:
        """Unbounded count for position q (rad): floor(q / delta + 1/2)."""
        return math.floor(q / self._delta + 0.5)

    def register(self, q: float) -> int:
        """The counter register's value (unsigned, wrapped) for position q."""
        return self.count(q) % self._modulus


class CounterUnwrapper:
    """Turns successive readings of a wrapping counter register into an unbounded count.

    Correct as long as the counter moves by less than half its range between two
    readings (2^31 counts for 32 bits, 32768 for 16 bits).
    """

    def __init__(self, counter_bits: int, initial_register: int = 0, initial_count: int | None = None):
        self._modulus = 1 << counter_bits
        self._half = self._modulus >> 1
        self.last_register = initial_register % self._modulus
        if initial_count is None:
            initial_count = self.last_register - self._modulus if self.last_register >= self._half else self.last_register
        self.count = initial_count

    def update(self, register: int) -> int:
        """Feed one register reading; returns the unbounded count."""
        delta = (register - self.last_register + self._half) % self._modulus - self._half
        self.last_register = register % self._modulus
        self.count += delta
        return self.count

    def state(self) -> dict:
        return {"last_register": self.last_register, "count": self.count}

    def load_state(self, state: dict) -> None:
        self.last_register = int(state["last_register"])
        self.count = int(state["count"])
