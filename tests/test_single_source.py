"""Each fact is written once: change it in its one place and it changes everywhere.

The sources are copied, one line per fact is changed in the copy, and a fresh Python
run from the copy builds the FMUs and the system file into a temporary folder and
reports what they (and the command line, the study, the identification) say. The
facts, and where each is written (docs/architecture.md, "Facts written in one place"):

- a friction default, T_c (fmus/models/paper.py): the plant's and the controller's
  FMUs, the .ssp's default sets and its oracle set, the docs' plant table;
- the nominal inertia (fmus/models/nominal.py): the controller's and the estimator's
  FMUs and default sets, the inertia the identification assumes; not the plant's;
- the run length and the step (fmus/models/paper.py): every FMU's and the .ssp's
  DefaultExperiment, the models' expected step, compare's and sweep's defaults, the
  metrics window, the identification's step;
- the plant's interface (fmus/models/plant.py): the plant FMU, the identification's
  driver and acquisition, the hardware adapter;
- a new scenario S5 (orchestrator/study/experiment.py): the .ssp's plant and oracle
  sets and compare's choices have it, and tests/test_docs.py fails until the docs do.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
COPIED = ("fmus", "orchestrator", "hardware", "docs", "tests", "README.md", "pyproject.toml")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "dist", "*.fmu", "*.ssp")

#: (file, the line as it is, the line changed): one line per fact
EDITS = {
    "friction default": ("fmus/models/paper.py", "T_C = 0.088 ", "T_C = 0.0901 "),
    "nominal inertia": ("fmus/models/nominal.py", 'J: float = inertia("nominal inertia")',
                        'J: float = inertia("nominal inertia", 0.3)'),
    "run length": ("fmus/models/paper.py", "STOP_TIME = 40.0 ", "STOP_TIME = 41.0 "),
    "step": ("fmus/models/paper.py", "STEP = 1e-3 ", "STEP = 2e-3 "),
    "plant interface": ("fmus/models/plant.py", '"measured position (encoder count times 2 pi / counts_per_rev)"',
                        '"the measured position, changed once"'),
    "scenario S5": ("orchestrator/study/experiment.py", '    "S4": "S1 plus ripple',
                    '    "S5": "S2 and S4 together",\n    "S4": "S1 plus ripple'),
}
S5_VALUES = ("orchestrator/study/experiment.py", '    "S4": {"ripple_amplitude"',
             '    "S5": {"friction_scale": 1.4, "ripple_amplitude": 0.02},\n    "S4": {"ripple_amplitude"')

#: run in the copy: build, then report what the FMUs, the .ssp and the code say
REPORT = r'''
import json, os, sys, zipfile
from pathlib import Path
from lxml import etree

out = Path(sys.argv[1])
from fmus.build import build_all
from orchestrator.study.systems import build_system

fmus = {p.stem: p for p in build_all(out / "dist")}
ssp = build_system(out / "dist", out / "ballscrew.ssp")

def model_description(fmu):
    with zipfile.ZipFile(fmu) as z:
        root = etree.fromstring(z.read("modelDescription.xml"))
    starts = {sv.get("name"): float(sv[0].get("start")) for sv in root.iter("ScalarVariable") if len(sv)}
    descriptions = {sv.get("name"): sv.get("description") for sv in root.iter("ScalarVariable")}
    return {"start": starts, "description": descriptions, "experiment": dict(root.find("DefaultExperiment").attrib)}

from orchestrator.cosim.ssp import SSPArchive
with SSPArchive(ssp) as desc:
    sets = {c.name: {s.name: s.values for s in c.parameter_sets} for c in desc.components}
    system = {"stop_time": desc.stop_time, "step": desc.step, "sets": sets,
              "own": {sp.name: sp.values for sp in desc.system_parameters}}

from orchestrator.cli import build_parser
parser = build_parser()
commands = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices
def _default(action):
    """An option's default: argparse's, or (None: the study's own, as sweep's) the one its help states."""
    import re
    found = re.search(r"default ([0-9.eE+-]+)", action.help or "")
    return action.default if action.default is not None else float(found.group(1)) if found else None
cli = {name: {"stop_time": _default(commands[name]._option_string_actions["--stop-time"])}
       for name in ("compare", "sweep")}
cli["compare"]["scenarios"] = list(commands["compare"]._option_string_actions["--scenario"].choices)

from fmus.models import BallScrewPlant, BacksteppingController, ControllerParams
from orchestrator.identify.acquisition import PLANT_OUTPUTS, run_experiment
from orchestrator.identify.api import _system_inertia
from orchestrator.identify.driver import ExperimentDriver
from orchestrator.study import experiment
from orchestrator.study.sweep import Study
code = {
    "nominal_step": BallScrewPlant().nominal_step, "sample_time": ControllerParams().sample_time,
    "identify_step": run_experiment.__defaults__[-1], "identify_J": _system_inertia(ssp, [], {}),
    "window": list(experiment.WINDOW), "window_for": list(experiment.window_for(experiment.STOP_TIME)),
    "study_stop_time": Study(system="x", vary={}).stop_time,
    "driver_inputs": {v.name: v.description for v in ExperimentDriver.inputs},
    "identify_reads": list(PLANT_OUTPUTS),
}
try:
    from hardware.adapter import BallScrewRig
    code["rig"] = {"interface": BallScrewRig.interface is not None and BallScrewRig.interface.name,
                   "outputs": {v.name: v.description for v in BallScrewRig.outputs}}
except Exception as exc:  # noqa: BLE001
    code["rig"] = {"error": repr(exc)}
print(json.dumps({"fmus": {k: model_description(p) for k, p in fmus.items()}, "system": system, "cli": cli,
                  "code": code}))
sys.stdout.flush()
os._exit(0)
'''


def _copy(tmp: Path, edits) -> Path:
    src = tmp / "src"
    for name in COPIED:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=IGNORE)
        else:
            shutil.copy2(ROOT / name, src / name)
    for file, old, new in edits:
        path = src / file
        text = path.read_text()
        assert text.count(old) == 1, f"{file}: the line {old!r} is not there once (the fact moved?)"
        path.write_text(text.replace(old, new))
    return src


def _run(src: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(src)}
    run = subprocess.run([sys.executable, *args], cwd=src, env=env, capture_output=True, text=True, timeout=600)
    if check:
        assert run.returncode == 0, run.stderr[-3000:]
    return run


@pytest.fixture(scope="module")
def changed(tmp_path_factory):
    """What the copy with every fact changed builds and says."""
    tmp = tmp_path_factory.mktemp("single_source")
    src = _copy(tmp, [*EDITS.values(), S5_VALUES])
    report = json.loads(_run(src, "-c", REPORT, str(tmp / "out")).stdout)
    return src, report


@pytest.fixture(scope="module")
def unchanged(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("single_source_ref")
    src = _copy(tmp, [])
    return json.loads(_run(src, "-c", REPORT, str(tmp / "out")).stdout)


def test_the_copy_unchanged_says_what_the_repository_says(unchanged):
    f, s = unchanged["fmus"], unchanged["system"]
    assert f["BallScrewPlant"]["start"]["T_c"] == 0.088 and f["BacksteppingController"]["start"]["J"] == 0.246
    assert s["stop_time"] == 40.0 and s["step"] == 1e-3 and "S5" not in s["sets"]["plant"]


def test_a_friction_default(changed):
    _, r = changed
    f, sets = r["fmus"], r["system"]["sets"]
    assert f["BallScrewPlant"]["start"]["T_c"] == 0.0901 and f["BacksteppingController"]["start"]["T_c"] == 0.0901
    assert sets["plant"]["S1"]["T_c"] == 0.0901 and sets["controller"]["ABFORO"]["T_c"] == 0.0901
    assert sets["controller"]["oracle-S1"]["T_c"] == 0.0901  # the oracle is told the plant's truth
    assert r["system"]["own"]["nominal"]["T_c"] == 0.0901
    assert sets["controller"]["oracle-S2"]["T_c"] == pytest.approx(0.0901 * 1.4, rel=1e-15)


def test_the_nominal_inertia(changed):
    _, r = changed
    f, sets = r["fmus"], r["system"]["sets"]
    assert f["BacksteppingController"]["start"]["J"] == 0.3 and f["DekfRnnEstimator"]["start"]["J"] == 0.3
    assert sets["controller"]["ABFORO"]["J"] == 0.3 and sets["estimator"]["default"]["J"] == 0.3
    assert r["system"]["own"]["nominal"]["J"] == 0.3
    assert r["code"]["identify_J"] == 0.3  # the identification assumes the controller's nominal J
    # the plant's J is the truth, apart from the nominal model
    assert f["BallScrewPlant"]["start"]["J"] == 0.246 and sets["plant"]["S1"]["J"] == 0.246


def test_the_run_length_and_the_step(changed):
    _, r = changed
    for identifier, md in r["fmus"].items():
        assert md["experiment"] == {"startTime": "0.0", "stopTime": "41.0", "stepSize": "0.002"}, identifier
    assert (r["system"]["stop_time"], r["system"]["step"]) == (41.0, 2e-3)
    assert r["cli"]["compare"]["stop_time"] == r["cli"]["sweep"]["stop_time"] == r["code"]["study_stop_time"] == 41.0
    assert r["code"]["window"] == r["code"]["window_for"] == [20.5, 41.0]
    c = r["code"]
    assert c["nominal_step"] == c["sample_time"] == c["identify_step"] == 2e-3
    assert r["fmus"]["BacksteppingController"]["start"]["sample_time"] == 2e-3


def test_the_plant_interface(changed):
    _, r = changed
    new = "the measured position, changed once"
    assert r["fmus"]["BallScrewPlant"]["description"]["q"] == new
    assert r["code"]["driver_inputs"]["q"] == new and r["code"]["identify_reads"] == ["q", "q_dot", "u_applied"]
    rig = r["code"]["rig"]
    if rig.get("interface") != "plant":
        pytest.skip(f"hardware/adapter.py does not offer PLANT_INTERFACE yet (issue 27): {rig}")
    assert rig["outputs"]["q"] == new


def test_a_new_scenario_shows_up_or_a_test_fails(changed):
    src, r = changed
    sets = r["system"]["sets"]
    assert sets["plant"]["S5"] == {"friction_scale": 1.4, "ripple_amplitude": 0.02}
    assert sets["controller"]["oracle-S5"]["T_c"] == pytest.approx(0.0901 * 1.4, rel=1e-15)
    assert "S5" in r["cli"]["compare"]["scenarios"]
    # the docs do not list it yet: their checks fail, naming what to do
    assert _run(src, "docs/tables.py", "--check", check=False).returncode == 1
    run = _run(src, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_docs.py",
               "-k", "generated or benchmark_table or compare", check=False)
    assert run.returncode == 1, run.stdout[-2000:]
    for failing in ("test_the_generated_tables_are_current", "test_the_benchmark_table_covers_the_experiment",
                    "cosim compare [--scenario S1|S2|S3|S4|all]"):
        assert failing in run.stdout, run.stdout[-3000:]
    # once the tables are written again, the parameter sets' table has it
    _run(src, "docs/tables.py")
    assert "| plant | `S5` | S2 and S4 together |" in (src / "docs" / "systems.md").read_text()
    assert "| `T_c` | 0.0901 |" in (src / "docs" / "models.md").read_text()


# -- the nominal model in a system file ------------------------------------------------------
@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> Path:
    from fmus.build import build_all
    from orchestrator.study.systems import build_system

    out = tmp_path_factory.mktemp("nominal_system")
    return build_system(build_all(out / "dist")[0].parent, out / "ballscrew.ssp")


def test_the_nominal_model_is_set_once_in_a_system(shipped, caplog):
    # the system's own parameter set "nominal" (SSP: a system-level binding mapped onto
    # hierarchical names) puts one value on every component parameter that is it
    from fmus.models import NominalParams
    from orchestrator.cosim.errors import UsageError
    from orchestrator.cosim.ssp import SSPArchive
    from orchestrator.cosim.system import open_system
    from orchestrator.study.experiment import nominal_targets

    with SSPArchive(shipped) as desc:
        (nominal,) = desc.system_parameters
        assert nominal.values == NominalParams().flat() and nominal.targets == nominal_targets()
        assert nominal.targets["J"] == ["controller.J", "estimator.J"]
    with open_system(shipped, "inprocess", [], {"nominal.J": 0.3, "nominal.T_c": 0.09}) as system:
        s = system.start_values
        assert (s["controller"]["J"], s["estimator"]["J"], s["controller"]["T_c"]) == (0.3, 0.3, 0.09)
        assert (s["plant"]["J"], s["plant"]["T_c"]) == (0.246, 0.088)  # the truth stays
    with open_system(shipped, "inprocess", ["oracle-S2"], {}) as system:  # a selected set wins over it
        assert system.start_values["controller"]["T_c"] == pytest.approx(0.1232, rel=1e-15)
    with pytest.raises(UsageError, match=r"^--set nominal.k_1: the system's nominal set has no k_1; known: J, T_c"):
        with open_system(shipped, "inprocess", [], {"nominal.k_1": 30.0}):
            pass
    caplog.clear()
    with open_system(shipped, "inprocess", [], {"controller.J": 0.3}):  # set apart: said once
        pass
    assert [r.getMessage() for r in caplog.records] == [
        "controller.J = 0.3, estimator.J = 0.246 are one parameter of the system (nominal.J) but differ; "
        "set nominal.J to change them together"]


def test_the_study_takes_the_nominal_model_once():
    from orchestrator.cosim.errors import UsageError
    from orchestrator.study.experiment import run_values

    abfo = run_values("S1", "R1", "ABFO", {"nominal.J": 0.3, "controller.k_1": 25.0})
    assert (abfo["controller.J"], abfo["estimator.J"], abfo["controller.k_1"]) == (0.3, 0.3, 25.0)
    assert "nominal.J" not in abfo
    # the nominal model is what every row but the oracle is told; the oracle is told the truth
    oracle = run_values("S2", "R1", "oracle", {"nominal.T_c": 0.09}, nominal={"nominal.J": 0.3})
    assert oracle["controller.T_c"] == pytest.approx(0.1232, rel=1e-15) and "controller.J" not in oracle
    with pytest.raises(UsageError, match="the nominal model has no k_9"):
        run_values("S1", "R1", "AB", {"nominal.k_9": 1.0})


def test_a_system_parameter_binding_without_a_mapping(tmp_path):
    # SSP 1.0: a system-level binding's names are hierarchical (component.variable); a
    # name that matches no component's variable is ignored
    from orchestrator.cosim.ssp import ComponentDescription, SystemDescription, read_ssd, ssd_document, ssv_document

    desc = SystemDescription("s", [ComponentDescription("a", "resources/A.fmu")], [])
    ssd = ssd_document(desc).replace(b"<ssd:Elements>", b'<ssd:ParameterBindings><ssd:ParameterBinding '
                                     b'source="p.ssv"/></ssd:ParameterBindings><ssd:Elements>')
    (tmp_path / "SystemStructure.ssd").write_bytes(ssd)
    (tmp_path / "p.ssv").write_bytes(ssv_document("p", {"a.k": 2.0, "b.k": 3.0, "loose": 1.0}))
    read = read_ssd(tmp_path / "SystemStructure.ssd")
    assert read.system_parameters[0].targets == {"a.k": ["a.k"]}
    assert read.start_values() == {"a": {"k": 2.0}}
