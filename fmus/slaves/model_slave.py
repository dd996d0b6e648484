"""One pythonfmu (FMI 2.0) slave for every model: register its variables, delegate everything.

:mod:`fmus.build` copies this file into each FMU as its slave script, with the
constants below filled in (the models package and the slave core are bundled under
names that carry the build's content hash, so FMUs of different builds never share a
module). Unchanged, the file runs in the source tree against ``fmus.models``. The
FMI-independent part (load checks, errors, get/set, state) is :mod:`.core`, shared
with the FMI 3.0 slave (model_slave3.py).

Behaviour of pythonfmu 0.7.0's C++ layer that shapes this class (measured, see
tests/test_fmus.py and docs/fmus.md, "Logging and errors"):

* A Python exception in any callback becomes fmi2Fatal (its repr is logged with status
  fatal); after a second one the instance is corrupt and a later call (fmi2Terminate)
  crashed the process. So nothing is raised after instantiation: the message is
  logged with status error, the instance remembers it, and every later ``do_step``
  logs it again and returns False, which the C++ layer turns into fmi2Discard. Setters
  and ``exit_initialization_mode`` cannot return a status through pythonfmu (its C++
  layer returns fmi2OK whenever the Python call returns): they log the error, return,
  and the next fmi2DoStep is refused. A failure to load (:func:`.core.prepare`, the
  isolation check) raises :class:`.core.LoadError`: fmi2Instantiate returns NULL.
* Log messages reach the host only when it instantiates with ``loggingOn = fmi2True``
  (or enables debug logging, with no categories or the message's category); otherwise
  pythonfmu drops every message, errors included: load failures also go to stderr.
  Messages are passed to the host's logger as printf formats, so a ``%`` is doubled.
* fmi2Reset makes a new instance of this class (pythonfmu calls ``__init__`` again):
  every variable back at its start value, as after fmi2Instantiate.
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

_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
# what this FMU runs, for the isolation check (none in the source tree, nor in a builder's
# private import of this script)
_LOADED = [] if MODELS_PACKAGE == "fmus.models" or __name__ not in sys.modules else [
    _core.loaded_digest(sys.modules[__name__]), _core.loaded_digest(_models), _core.loaded_digest(_core)]


class ModelSlave(_core.SlaveCore, Fmi2Slave):
    """FMI 2.0 co-simulation slave around one ``fmus.models.ModelInstance``."""

    models, errors, fmi_version, build_hash = _models, _errors, 2, BUILD_HASH
    STATUS = (Fmi2Status.ok, Fmi2Status.warning, Fmi2Status.discard, Fmi2Status.error, Fmi2Status.fatal)

    def __init__(self, **kwargs):
        identifier = kwargs.pop("model_identifier", None) or MODEL_IDENTIFIER
        super().__init__(**kwargs)
        _core.prepare(identifier, self.resources, fmi_version=2)  # this FMU's own build_info
        _core.check_isolation(self.resources, _LOADED, identifier, BUILD_HASH, fmi_version=2)
        self._setup_core(identifier)
        self._warn_pythonfmu(pythonfmu)
        for v in self.instance.variables:
            if v.causality == "parameter":
                variability = Fmi2Variability.tunable if v.name in self.tunable else Fmi2Variability.fixed
                initial = None
            else:
                variability = Fmi2Variability.continuous if v.type == "Real" else Fmi2Variability.discrete
                initial = Fmi2Initial.exact if v.causality == "output" else None
            kind = Real if v.type == "Real" else Integer
            self.register_variable(kind(v.name, causality=_CAUSALITY[v.causality], variability=variability,
                                        initial=initial, description=v.description, start=v.start))

    def log(self, msg, status=Fmi2Status.ok, category=None, debug=None):
        # the C++ layer hands messages to the host's logger as printf formats
        super().log(str(msg).replace("%", "%%"), status, category)

    # -- variable access ---------------------------------------------------------
    def get_real(self, vrs):
        return self._get(self.reals, "Real", vrs, float("nan"))

    def get_integer(self, vrs):
        return self._get(self.integers, "Integer", vrs, 0, int)

    def set_real(self, vrs, values):
        self._set(self.reals, "Real", vrs, values)

    def set_integer(self, vrs, values):
        self._set(self.integers, "Integer", vrs, [int(v) for v in values])

    # -- life cycle --------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time = float(start_time)

    def exit_initialization_mode(self):
        self._initialize()

    def do_step(self, current_time, step_size):
        return self._step(current_time, step_size)
