"""What a command reads: regular files of bounded size, and the settings of the environment.

Every file a command takes (a system archive, an .ssd, an .ssv, a study, a HIL log, a
rig's description) is checked here before it is opened for good: it must exist, be a
regular file (a FIFO would block the reader forever, /dev/zero would never end) and be
no larger than its kind's limit. :func:`read_input` reads such a file whole, opening it
without blocking and checking again on the open descriptor (the path may change
between the check and the read).

The limits (bytes):
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import UsageError

__all__ = ["check_input_file", "read_input", "archive_limits", "check_environment", "LIMITS", "SEED_RANGE",
           "check_seed"]

MiB = 1024**2
#: the largest file of each kind a command reads
LIMITS = {
    "archive": 2048 * MiB,   # an .ssp or an .fmu (what it expands to is limited apart: archive_limits)
    "document": 64 * MiB,    # an .ssd, .ssv, .dcpx, study .toml, modelDescription.xml
    "table": 2048 * MiB,     # a recorded CSV (cosim shadow's HIL log)
}
#: what an archive may expand to before anything is extracted (a zip bomb is refused);
#: COSIM_MAX_EXTRACTED_BYTES and COSIM_MAX_EXTRACTED_FILES raise (or lower) the limits
MAX_EXTRACTED_BYTES = 2 * 1024**3
MAX_EXTRACTED_FILES = 20_000
ENVIRONMENT = {"COSIM_MAX_EXTRACTED_BYTES": (MAX_EXTRACTED_BYTES, "bytes"),
               "COSIM_MAX_EXTRACTED_FILES": (MAX_EXTRACTED_FILES, "files")}
#: seeds of the command line: the 32-bit range every generator here takes
SEED_RANGE = (0, 2**32 - 1)

_KINDS = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a folder", stat.S_IFLNK: "a symbolic link"}

__doc__ += "".join(f"\n- {k}: {v // MiB} MiB" for k, v in LIMITS.items())


def _refuse_kind(path: Path, what: str, mode: int) -> None:
    if not stat.S_ISREG(mode):
        kind = _KINDS.get(stat.S_IFMT(mode), "not a regular file")
        raise UsageError(f"{what} {path} is {kind}, not a regular file; give a file")


def check_input_file(path: str | Path, what: str, kind: str = "document") -> os.stat_result:
    """A UsageError unless ``path`` is a readable regular file within ``kind``'s limit."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise UsageError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise UsageError(f"{what} {path}: {exc.strerror or exc}") from None
    _refuse_kind(path, what, st.st_mode)
    limit = LIMITS[kind]
    if st.st_size > limit:
        raise UsageError(f"{what} {path} is {st.st_size / MiB:.4g} MiB, more than the {limit // MiB} MiB a {kind} "
                         "may have here; give a smaller file")
    if not os.access(path, os.R_OK):
        raise UsageError(f"{what} {path} is not readable (permissions)")
    return st


def read_input(path: str | Path, what: str, kind: str = "document") -> bytes:
    """The content of a regular file within ``kind``'s limit (never blocks on a FIFO)."""
    path = Path(path)
    check_input_file(path, what, kind)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise UsageError(f"{what} {path}: {exc.strerror or exc}") from None
    try:
        _refuse_kind(path, what, os.fstat(fd).st_mode)  # the file opened is the one checked
        limit = LIMITS[kind]
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            size += len(chunk)
            if size > limit:
                raise UsageError(f"{what} {path} grew beyond the {limit // MiB} MiB a {kind} may have here")
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _environment_value(name: str) -> int:
    default, unit = ENVIRONMENT[name]
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        value = int(raw.strip())
    except ValueError:
        raise UsageError(f"{name}={raw!r} is not a whole number of {unit}; unset it or give e.g. {default}") from None
    if value < 1:
        raise UsageError(f"{name}={raw!r} must be at least 1 ({unit}); unset it or give e.g. {default}")
    return value


def archive_limits() -> tuple[int, int]:
    """(bytes, files) an archive may expand to (COSIM_MAX_EXTRACTED_BYTES, ..._FILES)."""
    return _environment_value("COSIM_MAX_EXTRACTED_BYTES"), _environment_value("COSIM_MAX_EXTRACTED_FILES")


def check_environment() -> None:
    """Every COSIM_* setting of the environment is valid (one line for the first that is not)."""
    for name in ENVIRONMENT:
        _environment_value(name)


def check_seed(value: int, what: str = "--seed") -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not SEED_RANGE[0] <= value <= SEED_RANGE[1]:
        raise UsageError(f"{what} {value!r} is not a whole number in [{SEED_RANGE[0]}, {SEED_RANGE[1]}]")
    return value
