"""One pythonfmu (FMI 2.0) slave for every model: register its variables, delegate everything.

:mod:`fmus.build` copies this file into each FMU as its slave script, with the
constants below filled in (the models package and the slave core are bundled under
names that carry the build's content hash, so FMUs of different builds never share a
module). Unchanged, the file runs in the source tree against ``fmus.models``. The
FMI-independent part (load checks, errors, get/set, state) is :mod:`.core`, shared
with the FMI 3.0 slave (model_slave3.py).

The class is the FMI 2.0 table (:data:`FMI`: pythonfmu's enums and variable classes)
over :class:`.core.SlaveCore`, which holds everything, for both versions. On Linux the
FMU's library is ours (fmus/native): a setter refused returns fmi2Error, an exception
out of the slave is fmi2Error with its traceback logged, every warning and error reaches
the host's logger whether logging is on or not. Where the build found no C compiler it
is pythonfmu 0.7.0's (and always on Windows), whose behaviour shaped the rest (measured,
tests/test_native.py; docs/fmus.md, "Logging and errors"):

* A Python exception in any callback becomes fmi2Fatal; after a second one the instance
  is corrupt. So nothing is raised after instantiation: the message is logged with
  status error, the instance remembers it, and every later ``do_step`` logs it again and
  returns False (fmi2Discard). Its setters and ``exit_initialization_mode`` return
  fmi2OK whenever the Python call returns. A failure to load (:func:`.core.prepare`,
  the isolation check, the GUID check) raises :class:`.core.LoadError`:
  fmi2Instantiate returns NULL.
* It drops every message, errors included, unless the host instantiates with
  ``loggingOn = fmi2True``: load failures also go to stderr under it.
* Both libraries pass messages to the host's logger as printf formats: a ``%`` is doubled.
* fmi2Reset makes a new instance of this class (``__init__`` again): every variable back
  at its start value, as after fmi2Instantiate.
* The FMU state is whatever Python object ``_get_fmu_state`` returns; here a JSON text of
  :meth:`ModelInstance.state` (every internal state, not only the registered variables;
  floats written with repr, so a round trip is exact).

Variables are registered once, in the order of ``Model.variables()``: pythonfmu's value
reference of a variable is its index there, which is also the instance's index, so
get/set go straight through with no second map (the registered getters and setters
are pythonfmu's defaults and are not called: get_real and friends are overridden).
Tunable parameters (``param(..., tunable=True)``) are registered with variability
tunable: set between steps, they retune the model (:meth:`ModelInstance.set`).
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
_core.prepare(MODEL_IDENTIFIER, os.path.dirname(os.path.abspath(__file__)), fmi_version=2)  # before the rest

import pythonfmu  # noqa: E402
from pythonfmu import Fmi2Slave  # noqa: E402
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability  # noqa: E402
from pythonfmu.variables import Integer, Real  # noqa: E402

_models = importlib.import_module(MODELS_PACKAGE)
_errors = importlib.import_module(MODELS_PACKAGE + ".errors")

#: what FMI 2.0 and pythonfmu name differently from FMI 3.0 (model_slave3.py has the other table)
FMI = _core.FmiTable(
    version=2, library=pythonfmu,
    status=(Fmi2Status.ok, Fmi2Status.warning, Fmi2Status.discard, Fmi2Status.error, Fmi2Status.fatal),
    causality={"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input, "output": Fmi2Causality.output},
    variability=(Fmi2Variability.tunable, Fmi2Variability.fixed, Fmi2Variability.continuous,
                 Fmi2Variability.discrete),
    initial_exact=Fmi2Initial.exact, kinds={"Real": (Real, "Real"), "Integer": (Integer, "Integer")},
    printf_log=True)
# what this FMU runs, for the isolation check (none in the source tree, nor in a builder's
# private import of this script)
_LOADED = [] if MODELS_PACKAGE == "fmus.models" or __name__ not in sys.modules else [
    _core.loaded_digest(sys.modules[__name__]), _core.loaded_digest(_models), _core.loaded_digest(_core)]


class ModelSlave(_core.SlaveCore, Fmi2Slave):
    """FMI 2.0 co-simulation slave around one ``fmus.models.ModelInstance``."""

    models, errors, fmi, build_hash, identifier, loaded = _models, _errors, FMI, BUILD_HASH, MODEL_IDENTIFIER, _LOADED

    def __init__(self, **kwargs):
        token, layer = kwargs.pop("fmi_token", None), kwargs.pop("fmi_layer", None)  # from our library only
        setup = {"model_identifier": kwargs.pop("model_identifier", None)}
        super().__init__(**kwargs)
        self._setup(setup, token, layer)

    get_real, get_integer = _core.SlaveCore.get_reals, _core.SlaveCore.get_integers
    set_real, set_integer = _core.SlaveCore.set_reals, _core.SlaveCore.set_integers
