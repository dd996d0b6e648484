"""What the vendor backends share: their URL options, the DAC code -> volts rule, and
a safe-state call that never raises.

The DAC code means volts by one rule for every vendor (:class:`DacMap`)::

    V = dac_offset + code * lsb,   lsb = 2 v_max / 2**dac_bits,   held within [dac_min, dac_max]

The adapter's code counts steps of its own ``actuator.lsb_volts`` (= 2 v_max / 2**dac_bits
of the system's rig parameters), so give the same ``v_max`` and ``dac_bits`` here and fold
any stage between the DAC and the amplifier (an offset removal, a gain) into the rig's
``actuator.k_amp``.
"""
from __future__ import annotations

import dataclasses
import logging
import math

from orchestrator.cosim.errors import UsageError

log = logging.getLogger("hardware.vendors")

__all__ = ["Options", "DacMap", "dac_map", "best_effort"]


class Options:
    """A rig URL's query options, each read once by name; :meth:`done` rejects the rest
    (a misspelt option must not fall back to its default silently)."""

    def __init__(self, url: str, query: dict[str, str]):
        self.url, self.query, self.known = url, dict(query), []

    def text(self, name: str, default: str) -> str:
        self.known.append(name)
        return self.query.get(name, default).strip()

    def number(self, name: str, default: float | None, unit: str, *, positive: bool = False) -> float | None:
        raw = self.text(name, "" if default is None else repr(default))
        if raw == "" and default is None:
            return None
        try:
            value = float(raw)
        except ValueError:
            raise UsageError(f"--rig {self.url}: {name}={raw!r} is not a number ({unit})") from None
        if not math.isfinite(value) or (positive and value <= 0.0):
            raise UsageError(f"--rig {self.url}: {name}={raw} must be {'positive and ' if positive else ''}"
                             f"finite ({unit})")
        return value

    def integer(self, name: str, default: int, low: int, high: int) -> int:
        raw = self.text(name, str(default))
        if not raw.isdigit() or not low <= int(raw) <= high:
            raise UsageError(f"--rig {self.url}: {name}={raw!r} must be an integer in {low}..{high}")
        return int(raw)

    def choice(self, name: str, default: str, choices: tuple[str, ...]) -> str:
        raw = self.text(name, default).lower()
        if raw not in choices:
            raise UsageError(f"--rig {self.url}: {name}={raw!r}; use one of {', '.join(choices)}")
        return raw

    def done(self) -> None:
        unknown = sorted(set(self.query) - set(self.known))
        if unknown:
            raise UsageError(f"--rig {self.url}: unknown option{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(unknown)}; known: {', '.join(self.known)}")


@dataclasses.dataclass(frozen=True)
class DacMap:
    """Signed DAC code -> output volts: ``V = offset + code * lsb`` with ``lsb = 2 v_max /
    2**bits``, held within ``[low, high]`` (the converter's own range).

    Attributes: offset (V, the output for code 0: the amplifier's zero), v_max (V, half the
    span the codes -2**(bits-1) .. 2**(bits-1) cover), bits (the code's resolution), low and
    high (V, what the converter can put out).
    """

    offset: float
    v_max: float
    bits: int
    low: float
    high: float

    @property
    def lsb(self) -> float:
        """Volts per code step."""
        return 2.0 * self.v_max / 2**self.bits

    @property
    def zero(self) -> float:
        """The output for code 0 (the safe state)."""
        return self.volts(0)

    def volts(self, code: int) -> float:
        return min(max(self.offset + int(code) * self.lsb, self.low), self.high)

    def check(self, url: str) -> "DacMap":
        """UsageError unless every code maps inside [low, high]."""
        lo, hi = self.offset - self.v_max, self.offset + self.v_max - self.lsb
        if not self.low <= lo <= hi <= self.high:
            raise UsageError(f"--rig {url}: dac_offset {self.offset:g} V +- v_max {self.v_max:g} V spans "
                             f"{lo:g}..{hi:g} V, outside the DAC's {self.low:g}..{self.high:g} V; lower v_max or "
                             "move dac_offset (a bipolar amplifier input needs an offset, or a +-10 V DAC)")
        return self


def dac_map(o: Options, offset: float, v_max: float, low: float, high: float) -> DacMap:
    return DacMap(offset=o.number("dac_offset", offset, "V"), v_max=o.number("v_max", v_max, "V", positive=True),
                  bits=o.integer("dac_bits", 12, 1, 32), low=o.number("dac_min", low, "V"),
                  high=o.number("dac_max", high, "V")).check(o.url)



def best_effort(url: str, what: str, fn, *args, **kwargs) -> bool:
    """fn(*args, **kwargs); a failure is logged, never raised (the safe state and close).
    Returns whether it succeeded."""
    try:
        fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - the safe state and close must not raise
        log.warning("rig %s: %s failed: %s", url, what, exc)
        return False
    return True
