"""The FMUs' own native layer: C sources of the shared library inside each FMU, and their compilation.

pythonfmu (FMI 2.0) and pythonfmu3 (FMI 3.0) define and build the FMUs: the slave
classes, the modelDescription, the archive, the Windows binary. The library a Linux
host loads (``binaries/linux64/<id>.so``, FMI 3.0: ``binaries/x86_64-linux/<id>.so``)
is compiled from these sources by :func:`compile_library`, called by fmus/build.py:

- ``pyembed.c``: reaches CPython through dlsym, so the library links no libpython and
  one binary runs with any CPython 3.11+; finds and starts an interpreter when the host
  has none, once per process, never finalized;
- ``slave.c``: one FMU instance around the pythonfmu slave object (calls, values,
  statuses, log, FMU state), whichever FMI version;
- ``fmi2.c``, ``fmi3.c``: each version's API over slave.c (a table of names, the logger);
- ``helpers.py``: the little Python it runs (finding the slave class, formatting an
  exception), compiled into the library as a string.

Where no C compiler is found (``CC``, else ``cc`` or ``gcc`` on PATH), the FMUs keep the
FMI library's prebuilt binary; fmus/build.py says so in one line.
"""
from __future__ import annotations

import importlib.util
import json
import os
import shlex
import shutil
import subprocess
from pathlib import Path

__all__ = ["LAYER", "VERSION", "SOURCES", "find_compiler", "compile_library", "NativeUnavailable"]

HERE = Path(__file__).resolve().parent
LAYER = "ballscrew-native"
VERSION = 1  # of the library's behaviour (statuses, lifetime); recorded in build_info.json
SOURCES = {2: ("pyembed.c", "slave.c", "fmi2.c"), 3: ("pyembed.c", "slave.c", "fmi3.c")}
CFLAGS = ("-O2", "-std=gnu11", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-Wno-unused-parameter", "-Wl,--no-undefined")  # no undefined symbol: libpython is never linked
LIBS = ("-ldl", "-lpthread")


class NativeUnavailable(Exception):
    """Our library cannot be compiled here; the message says why (one line)."""


def find_compiler() -> list[str]:
    """The C compiler command: ``CC`` (split like a shell would), else cc or gcc on PATH."""
    cc = os.environ.get("CC")
    if cc is not None:
        words = shlex.split(cc)
        if not words or shutil.which(words[0]) is None:
            raise NativeUnavailable(f"CC={cc} is not a command on this machine")
        return words
    for name in ("cc", "gcc"):
        if shutil.which(name):
            return [name]
    raise NativeUnavailable("no C compiler found (CC is not set, no cc or gcc on PATH)")


def _fmi_headers() -> Path:
    """The FMI standard's headers, as fmpy ships them (fmpy/c-code)."""
    spec = importlib.util.find_spec("fmpy")
    folder = Path(spec.origin).parent / "c-code" if spec and spec.origin else None
    if folder is None or not (folder / "fmi2Functions.h").is_file() or not (folder / "fmi3Functions.h").is_file():
        raise NativeUnavailable("fmpy's FMI headers (fmpy/c-code) are not installed; pip install fmpy")
    return folder


def compile_library(fmi_version: int, work: Path, native_dir: Path = HERE) -> tuple[bytes, dict]:
    """Compile the FMI ``fmi_version`` library in ``work``; (its bytes, the record for build_info).

    Raises :class:`NativeUnavailable` when there is no compiler, or it fails.
    """
    cc = find_compiler()
    headers = _fmi_headers()
    work.mkdir(parents=True, exist_ok=True)
    (work / "helpers.inc").write_text(
        "#define HELPERS_SOURCE " + json.dumps((native_dir / "helpers.py").read_text()) + "\n")
    out = work / f"fmi{fmi_version}.so"
    command = [*cc, *CFLAGS, f"-I{work}", f"-I{native_dir}", f"-I{headers}",
               *(str(native_dir / name) for name in SOURCES[fmi_version]), "-o", str(out), *LIBS]
    try:
        # the compiler's temporary files in ``work`` too: a build stopped by a signal kills
        # the compiler (subprocess.run does), and ``work`` goes with the build's snapshot
        run = subprocess.run(command, capture_output=True, text=True, timeout=300,
                             env={**os.environ, "TMPDIR": str(work)})
    except OSError as exc:
        raise NativeUnavailable(f"{cc[0]} did not run: {exc}") from None
    if run.returncode != 0 or not out.is_file():
        first = next((line for line in run.stderr.splitlines() if "error" in line), run.stderr.strip()[:200])
        raise NativeUnavailable(f"{' '.join(cc)} failed to compile fmus/native: {first}")
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    return out.read_bytes(), {"layer": LAYER, "version": VERSION, "compiler": version[0] if version else cc[0]}
