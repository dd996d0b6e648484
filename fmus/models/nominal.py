"""The nominal model: what the control side is told about the plant, declared once.

The plant's own ``J`` (with ``J_load``) and friction are the truth; this record is what
the controller (its law, its observers, h(v) and the initial estimates) and the
estimator (its disturbance observer) believe. Both take it as a group
(:func:`.params.group`), so the flat names stay ``J``, ``T_c``, ... in each FMU, and a
Python user who sets the nominal inertia builds one record::

    nominal = NominalParams(J=0.3)
    ControllerParams(nominal=nominal), EstimatorParams(nominal=nominal)

The estimator takes the inertia only (its disturbance observer needs no friction).
"""
from __future__ import annotations

import dataclasses

from .friction import LuGreParams
from .paper import inertia
from .params import Params, group

__all__ = ["NominalParams"]


@dataclasses.dataclass(frozen=True)
class NominalParams(Params):
    """The nominal inertia and friction (defaults: paper Table 1, sigma_2 ours)."""

    J: float = inertia("nominal inertia")
    friction: LuGreParams = group(LuGreParams, describe="nominal {} (in h and the initial estimates)")
