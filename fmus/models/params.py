"""Parameter records with units, ranges and validation.

A params class is a frozen dataclass whose fields are declared with :func:`param`;
the metadata (unit, description, range) is the single source for validation, for
the FMU variable tables and for the README's tables.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from .errors import ParameterError

__all__ = ["param", "Params", "ParamSpec"]


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """What a parameter means and which values it may take."""

    unit: str
    description: str
    ge: float | None = None  # inclusive lower bound
    gt: float | None = None  # exclusive lower bound
    le: float | None = None  # inclusive upper bound
    lt: float | None = None  # exclusive upper bound
    integer: bool = False

    def range_text(self) -> str:
        lo = f"[{self.ge:g}" if self.ge is not None else (f"({self.gt:g}" if self.gt is not None else "(-inf")
        hi = f"{self.le:g}]" if self.le is not None else (f"{self.lt:g})" if self.lt is not None else "inf)")
        kind = "an integer in " if self.integer else ""
        return f"{kind}{lo}, {hi}"

    def check(self, owner: str, name: str, value: Any) -> None:
        where = f"{owner}.{name}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where} = {value!r} is not a number; give a value in {self.range_text()}")
        if not math.isfinite(value):
            raise ParameterError(f"{where} = {value} is not finite; give a value in {self.range_text()}")
        ok = (
            (self.ge is None or value >= self.ge)
            and (self.gt is None or value > self.gt)
            and (self.le is None or value <= self.le)
            and (self.lt is None or value < self.lt)
            and (not self.integer or float(value).is_integer())
        )
        if not ok:
            unit = f" {self.unit}" if self.unit and self.unit != "1" else ""
            raise ParameterError(f"{where} = {value:g}{unit} is out of range; allowed: {self.range_text()}")


def param(default: float, unit: str, description: str, **bounds: Any) -> Any:
    """Declare a dataclass field that is a physical parameter."""
    return dataclasses.field(default=default, metadata={"spec": ParamSpec(unit, description, **bounds)})


@dataclasses.dataclass(frozen=True)
class Params:
    """Base of every params record: checks each field against its spec on creation."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in dataclasses.fields(self):
            spec = f.metadata.get("spec")
            if spec is not None:
                value = getattr(self, f.name)
                spec.check(owner, f.name, value)
                if spec.integer:
                    object.__setattr__(self, f.name, int(value))
        self._check_relations()

    def _check_relations(self) -> None:
        """Constraints between fields; subclasses raise ParameterError."""

    @classmethod
    def specs(cls) -> dict[str, tuple[Any, ParamSpec]]:
        """``{name: (default, spec)}`` in declaration order."""
        return {
            f.name: (f.default, f.metadata["spec"])
            for f in dataclasses.fields(cls)
            if "spec" in f.metadata
        }

    def replace(self, **changes: Any) -> "Params":
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            names = ", ".join(sorted(unknown))
            raise ParameterError(
                f"{type(self).__name__} has no parameter {names}; known: {', '.join(self.specs())}"
            )
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
