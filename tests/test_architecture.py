"""The shape of the code: the models import no FMI, the generic master needs no study."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODELS = sorted((ROOT / "fmus" / "models").glob("*.py"))


@pytest.mark.parametrize("module", [p.name for p in MODELS])
def test_models_import_only_the_standard_library_numpy_and_themselves(module):
    # bundled into FMUs that have numpy only: no scipy, no FMI (pythonfmu, fmpy), nothing
    # of the rest of the repository
    tree = ast.parse((ROOT / "fmus" / "models" / module).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level > 0:
                continue  # relative: the package itself
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            assert top == "numpy" or top in sys.stdlib_module_names or top == "__future__", (module, name)


def test_every_models_module_is_checked():
    assert len(MODELS) >= 15 and {"plant.py", "contract.py", "instance.py"} <= {p.name for p in MODELS}


def test_the_generic_package_imports_without_the_study():
    code = (
        "import sys, importlib, pkgutil\n"
        "import orchestrator.cosim as c\n"
        "for m in pkgutil.iter_modules(c.__path__):\n"
        "    importlib.import_module('orchestrator.cosim.' + m.name)\n"
        "bad = [m for m in sys.modules if m.startswith('orchestrator.study') or m in ('orchestrator.cli', "
        "'orchestrator.api')]\n"
        "assert not bad, bad\n"
        "print(len([m for m in sys.modules if m.startswith('orchestrator.cosim.')]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) >= 8


def test_the_front_door_starts_without_the_optimizers():
    # every command line imports orchestrator.cli; scipy.optimize (0.45 s of the 0.9 s a
    # bare `cosim --help` took) is identify's fit only, imported where the fit runs
    # (the parser built, not main(): the command line leaves by os._exit, which would hide
    # a failed assertion's status)
    code = ("import sys\n"
            "from orchestrator.cli import build_parser\n"
            "build_parser()  # every command's options\n"
            "print('orchestrator.identify.cli' in sys.modules, 'scipy.optimize' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "False"]


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
@pytest.mark.parametrize("during", ["orchestrator.cosim", "orchestrator.cli"])
def test_a_signal_while_the_entry_point_imports_is_one_line_and_its_status(during, sig, status):
    # the signal is sent from inside the import of the policy (orchestrator.cosim) or of
    # the command line (orchestrator.cli), so that it arrives there and nowhere else: the
    # entry point's first handler, then the policy's EXIT phase, end it with one line
    code = ("import builtins, os, signal\n"
            "real = builtins.__import__\n"
            "def spy(name, *args, **kw):\n"
            f"    if name == {during!r}:\n"
            f"        os.kill(os.getpid(), signal.{sig})\n"
            "    return real(name, *args, **kw)\n"
            "builtins.__import__ = spy\n"
            "import orchestrator._entry\n"
            "print('not stopped')\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout, r.stderr) == (status, "", f"cosim: stopped by {sig} before anything started\n")


def test_no_import_cycles_and_no_long_functions():
    tool = ROOT.parent / "shared" / "tools" / "structure.py"
    if not tool.exists():
        pytest.skip("../shared/tools/structure.py is not beside the repository")
    r = subprocess.run([sys.executable, str(tool), "."], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "0 import cycles" in r.stdout and "0 FMI imports" in r.stdout, r.stdout
    assert " 0 functions > 60 lines" in " " + r.stdout.splitlines()[-1], r.stdout
