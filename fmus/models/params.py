"""Parameter records with units, ranges and validation, composed from smaller records.

A params class is a frozen dataclass whose fields are declared with :func:`param` (a
number with its unit, meaning and range) or :func:`group` (a nested record, e.g. the
plant's friction, actuator and encoder). The metadata is the single source for
validation, for the FMU variable tables and for the parameter tables of docs/models.md
(tests/test_docs.py checks them).

Outside a model, parameters have flat names (the FMI variables, ``cosim --set
plant.T_c=...``): a nested record's fields appear under their own names, or under a
prefix or a rename given where the group is declared. :meth:`Params.flat_params`
lists them, :meth:`Params.from_flat` builds a record from flat values and
:meth:`Params.flat` gives them back.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Mapping

from .errors import ParameterError

__all__ = ["param", "group", "Params", "ParamSpec", "FlatParam"]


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
    tunable: bool = False  # may change between steps after initialization (FMI variability "tunable")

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


@dataclasses.dataclass(frozen=True)
class _Group:
    record: type
    prefix: str
    names: Mapping[str, str]
    describe: str  # "{}" or e.g. "nominal {}": how the record's descriptions read here
    ranges: Mapping[str, Mapping[str, Any]]  # narrower bounds here (the owner checks them)
    only: tuple[str, ...] | None  # the record's fields that are parameters here (None: all)

    def flat_name(self, field: str) -> str:
        return self.names.get(field, self.prefix + field)

    def spec(self, field: str, spec: ParamSpec) -> ParamSpec:
        return dataclasses.replace(spec, description=self.describe.format(spec.description),
                                   **self.ranges.get(field, {}))


@dataclasses.dataclass(frozen=True)
class FlatParam:
    """One parameter under its flat name: where it sits in the record, its default and spec."""

    name: str
    path: tuple[str, ...]
    default: Any
    spec: ParamSpec


def param(default: float, unit: str, description: str, *, tunable: bool = False, **bounds: Any) -> Any:
    """Declare a dataclass field that is a physical parameter.

    ``tunable=True``: a master may change it between steps after initialization (the
    model takes the new value through :meth:`.contract.Model.retune`); by default a
    parameter is fixed once the model is built (structure, sizes, initial values).
    """
    spec = ParamSpec(unit, description, tunable=tunable, **bounds)
    return dataclasses.field(default=default, metadata={"spec": spec})


def group(record: type, *, prefix: str = "", names: Mapping[str, str] | None = None, describe: str = "{}",
          default: Any = None, ranges: Mapping[str, Mapping[str, Any]] | None = None,
          only: tuple[str, ...] | None = None) -> Any:
    """Declare a field that is a nested params record (default: ``default`` or the
    record's own defaults).

    Its fields get the flat names ``prefix + field``, or ``names[field]`` where given;
    ``describe`` formats their descriptions (e.g. ``"nominal {}"``); ``ranges`` states
    narrower bounds for some fields (e.g. ``{"n_inputs": {"ge": 2, "le": 2}}``), which
    the owning record must check in its ``_check_relations``; ``only`` names the fields
    that are parameters here (e.g. the estimator takes ``J`` of the nominal model and not
    its friction: the others keep their defaults and are not part of the flat names).
    """
    fields = {f.name for f in dataclasses.fields(record)}
    if only is not None and not set(only) <= fields:
        raise TypeError(f"group({record.__name__}, only=...): no field {sorted(set(only) - fields)[0]!r}")
    meta = _Group(record, prefix, dict(names or {}), describe, dict(ranges or {}), None if only is None else tuple(only))
    factory = record if default is None else (lambda: default)
    return dataclasses.field(default_factory=factory, metadata={"group": meta})


@dataclasses.dataclass(frozen=True)
class Params:
    """Base of every params record: checks each field against its spec on creation."""

    _flat_cache: ClassVar[dict[type, dict[str, FlatParam]]] = {}

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in dataclasses.fields(self):
            spec = f.metadata.get("spec")
            value = getattr(self, f.name)
            if spec is not None:
                spec.check(owner, f.name, value)
                if spec.integer:
                    object.__setattr__(self, f.name, int(value))
            elif "group" in f.metadata and not isinstance(value, f.metadata["group"].record):
                raise ParameterError(f"{owner}.{f.name} must be a {f.metadata['group'].record.__name__}, "
                                     f"not {type(value).__name__}")
        self._check_relations()

    def _check_relations(self) -> None:
        """Constraints between fields; subclasses raise ParameterError."""

    def check_step(self, dt: float) -> None:
        """Raise ParameterError when one communication step of ``dt`` s is more than a model
        with these parameters can take in bounded time (default: any step)."""

    # -- flat names ---------------------------------------------------------------
    @classmethod
    def flat_params(cls) -> dict[str, FlatParam]:
        """Every parameter under its flat name, in declaration order (nested records inline)."""
        cached = Params._flat_cache.get(cls)
        if cached is None:
            cached = {}
            defaults = cls()
            for fp in _flatten(cls, (), lambda name: name, lambda name, spec: spec):
                if fp.name in cached:
                    raise TypeError(f"{cls.__name__}: the flat parameter name {fp.name!r} is used twice")
                cached[fp.name] = dataclasses.replace(fp, default=_get(defaults, fp.path))
            Params._flat_cache[cls] = cached
        return cached

    @classmethod
    def from_flat(cls, values: Mapping[str, Any] | None = None, **more: Any):
        """A record from flat values (the rest at their defaults), validated."""
        values = {**(values or {}), **more}
        specs = cls.flat_params()
        unknown = [k for k in values if k not in specs]
        if unknown:
            raise ParameterError(f"{cls.__name__} has no parameter {', '.join(sorted(unknown))}; "
                                 f"known: {', '.join(specs)}")
        for name, value in values.items():  # by the names the caller used
            specs[name].spec.check(cls.__name__, name, value)
        nested: dict = {}
        for name, value in values.items():
            *outer, leaf = specs[name].path
            node = nested
            for key in outer:
                node = node.setdefault(key, {})
            node[leaf] = value
        return _build(cls, nested)

    @classmethod
    def flat_names_in(cls, record: type) -> dict[str, str]:
        """The flat parameters that come from a group of type ``record``: flat name here ->
        flat name inside the record (the controller's ``{"J": "J", "T_c": "T_c", ...}``
        for :class:`.nominal.NominalParams`)."""
        inner = {fp.path: name for name, fp in record.flat_params().items()}
        groups = {f.name for f in dataclasses.fields(cls) if "group" in f.metadata and f.metadata["group"].record is record}
        return {name: inner[fp.path[1:]] for name, fp in cls.flat_params().items() if fp.path[0] in groups}

    def flat(self) -> dict[str, Any]:
        """The flat values of this record (the inverse of :meth:`from_flat`)."""
        return {name: _get(self, fp.path) for name, fp in self.flat_params().items()}

    def replace(self, **changes: Any):
        """A copy with some parameters changed, by flat name (validated again)."""
        return type(self).from_flat({**self.flat(), **changes})


def _flatten(cls: type, path: tuple[str, ...], rename, respec, only=None) -> list[FlatParam]:
    """The FlatParams of cls's fields (those in ``only``, if given): rename(field) and
    respec(field, spec) say how an enclosing group presents them."""
    out = []
    for f in dataclasses.fields(cls):
        if only is not None and f.name not in only:
            continue
        if "spec" in f.metadata:
            out.append(FlatParam(rename(f.name), path + (f.name,), f.default, respec(f.name, f.metadata["spec"])))
        elif "group" in f.metadata:
            g = f.metadata["group"]
            out += _flatten(g.record, path + (f.name,),
                            lambda name, g=g, outer=rename: outer(g.flat_name(name)),
                            lambda name, spec, g=g, outer=rename, outer_spec=respec:
                                outer_spec(g.flat_name(name), g.spec(name, spec)), g.only)
    return out


def _get(record: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        record = getattr(record, key)
    return record


def _build(cls: type, nested: Mapping[str, Any], base: Any = None):
    """cls with the values in ``nested`` (a tree by field), the rest from ``base`` (by
    default cls's own defaults, whose groups may have defaults of their own)."""
    if base is None:
        base = cls()
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in nested:
            continue
        if "group" in f.metadata:
            kwargs[f.name] = _build(f.metadata["group"].record, nested[f.name], getattr(base, f.name))
        else:
            kwargs[f.name] = nested[f.name]
    return dataclasses.replace(base, **kwargs)
