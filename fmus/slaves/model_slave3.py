"""One pythonfmu3 (FMI 3.0 co-simulation) slave for every model; the twin of model_slave.py.

:mod:`fmus.build` copies this file into each FMI 3.0 FMU as its slave script, the
constants filled in as for FMI 2.0; the FMI-independent part is :mod:`.core`. The
variables are the same, with the same value references (the index in
``Model.variables()``); FMI 3.0 types: Real -> Float64, Integer -> Int32. The build
adds the independent variable ``time`` (FMI 3.0 requires one), value reference
``len(variables)``, read here as the model's clock.

The class is the FMI 3.0 table (:data:`FMI`) over :class:`.core.SlaveCore`, as
model_slave.py is FMI 2.0's. The library a Linux host loads is ours (fmus/native), or,
where the build found no C compiler, pythonfmu3 0.3.4's, whose behaviour is pinned in
tests/test_native.py: an exception becomes fmi3Fatal or fmi3Error, so nothing is
raised after instantiation; its fmi3EnterInitializationMode drops the start time (the
model is built at t = 0 and, if the first fmi3DoStep starts elsewhere, built again
there: :meth:`.core.SlaveCore.do_step`). The class is found by a regular expression over
this file: the ``class`` line must name ``Fmi3Slave`` literally.
"""
from __future__ import annotations

import importlib
import os
import sys

MODELS_PACKAGE = "fmus.models"  # fmus/build.py: "ballscrew_models_<hash>"
SLAVE_CORE = "fmus.slaves.core"  # fmus/build.py: "ballscrew_slave_core_<hash>"
MODEL_IDENTIFIER = ""  # fmus/build.py: the model identifier
BUILD_HASH = ""  # fmus/build.py: content hash of the sources this FMU was built from

_core = importlib.import_module(SLAVE_CORE)
_core.prepare(MODEL_IDENTIFIER, os.path.dirname(os.path.abspath(__file__)), fmi_version=3)  # before the rest

import pythonfmu3  # noqa: E402
from pythonfmu3 import Fmi3Slave  # noqa: E402
from pythonfmu3.enums import Fmi3Causality, Fmi3Initial, Fmi3Status, Fmi3Variability  # noqa: E402
from pythonfmu3.variables import Float64, Int32  # noqa: E402

_models = importlib.import_module(MODELS_PACKAGE)
_errors = importlib.import_module(MODELS_PACKAGE + ".errors")

#: what FMI 3.0 and pythonfmu3 name differently from FMI 2.0 (model_slave.py has the other table)
FMI = _core.FmiTable(
    version=3, library=pythonfmu3,
    status=(Fmi3Status.ok, Fmi3Status.warning, Fmi3Status.discard, Fmi3Status.error, Fmi3Status.fatal),
    causality={"parameter": Fmi3Causality.parameter, "input": Fmi3Causality.input, "output": Fmi3Causality.output},
    variability=(Fmi3Variability.tunable, Fmi3Variability.fixed, Fmi3Variability.continuous,
                 Fmi3Variability.discrete),
    initial_exact=Fmi3Initial.exact, kinds={"Real": (Float64, "Float64"), "Integer": (Int32, "Int32")},
    printf_log=False)
# what this FMU runs, for the isolation check (none in the source tree, nor in a builder's
# private import of this script)
_LOADED = [] if MODELS_PACKAGE == "fmus.models" or __name__ not in sys.modules else [
    _core.loaded_digest(sys.modules[__name__]), _core.loaded_digest(_models), _core.loaded_digest(_core)]


class ModelSlave3(_core.SlaveCore, Fmi3Slave):
    """FMI 3.0 co-simulation slave around one ``fmus.models.ModelInstance``."""

    models, errors, fmi, build_hash, identifier, loaded = _models, _errors, FMI, BUILD_HASH, MODEL_IDENTIFIER, _LOADED

    def __init__(self, **kwargs):
        token, layer = kwargs.pop("fmi_token", None), kwargs.pop("fmi_layer", None)  # from our library only
        setup = {"model_identifier": kwargs.pop("model_identifier", None)}
        super().__init__(**kwargs)
        self._setup(setup, token, layer)

    get_float64, get_int32 = _core.SlaveCore.get_reals, _core.SlaveCore.get_integers
    set_float64, set_int32 = _core.SlaveCore.set_reals, _core.SlaveCore.set_integers
