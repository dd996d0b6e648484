"""Writing results safely: one writer per output, and outputs that never lie.

An output is a *set*: the data file, its own meta.json, and what goes with it (a timing
report, a report, figures). Every command writes its set the same way:

- :class:`OutputLock`: one writer at a time. An exclusive ``flock`` on an open
  descriptor of ``<output>.lock``: the kernel releases it when the process ends,
  however it ends, so a crashed run never blocks the next one, and a second run on the
  same output is refused with one line naming the first. Race-free: after the lock is
  granted, the holder checks that the path still names the file it locked (the previous
  holder removes the path while it still holds the lock, so a process that locked the
  removed file sees the mismatch and tries again). Three processes taking one lock
  10 000 times never overlap (tests/test_reliability.py, bench/bench_lock.py).
- :class:`OutputFile` (``--output a.csv``) and :class:`OutputFolder` (``--out DIR``):
  every member is written under a temporary name (``a.csv.partial``, or a staging
  folder ``DIR/.partial-<pid>/``) and :meth:`publish` renames the members into place
  only when the set is whole and flushed (fsync), with the set's meta.json
  (``a.csv.meta.json``, ``DIR/meta.json``) last: it names every member with its size
  (and SHA-256), the status (completed, interrupted, failed) and the command's own
  record. The previous set's meta is removed before the first member is renamed and
  its members that the new set does not have are removed, so a meta.json never
  describes files of another run. Room for the meta is reserved when the set is
  opened, so a full disk can still say in it what happened.
- A set that is left without :meth:`publish` (bad input, a failure or a signal before
  anything worth keeping was recorded) is *aborted*: its temporary files are removed
  and the previous complete set is untouched.
- :func:`check_writable` and :func:`check_writable_folder`: before anything runs, and
  without creating anything.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any, Iterator

from . import signals
from .errors import OutputError, UsageError

__all__ = ["OutputLock", "OutputFile", "OutputFolder", "check_writable", "check_writable_folder", "partial_path",
           "meta_path", "sibling", "read_meta"]

META_RESERVE = 64 * 1024  # bytes kept for the meta.json from the start (a full disk can still say what happened)
HASH_LIMIT = 64 * 1024**2  # members up to this size get a SHA-256 in the meta; larger ones their size only
STAGING_PREFIX = ".partial-"


def partial_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


def sibling(output: Path, suffix: str) -> Path:
    """A member of a file output's set: ``a.csv`` -> ``a.csv.<suffix>``."""
    return output.with_name(f"{output.name}.{suffix}")


def meta_path(output: Path) -> Path:
    """The meta.json of a file output (``a.csv.meta.json``: a.csv and a.mat do not share one)."""
    return sibling(Path(output), "meta.json")


def read_meta(path: Path) -> dict | None:
    """A meta.json's content, or None when it is missing or not a whole JSON object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _nearest_existing(path: Path) -> Path:
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def check_writable(path: Path, what: str) -> None:
    """Refuse a file output that cannot be written, creating nothing."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{what} {path} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise UsageError(f"{what} {path} is not a regular file; give a file name in a folder")
    parent = _nearest_existing(path.parent)
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write {what} {path}: {parent} is not a writable folder")
    if path.exists() and not os.access(path, os.W_OK):
        raise UsageError(f"cannot write {what} {path}: the file is read-only")
    if path.parent.exists() and not os.access(path.parent, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write {what} {path}: {path.parent} is not writable")


def check_writable_folder(folder: Path, what: str = "--out") -> None:
    """Refuse a folder output that cannot be written (a file, a read-only place), creating nothing."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{what} {folder} is a file; give a folder")
    parent = _nearest_existing(folder)
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write {what} {folder}: {parent} is not a writable folder")
    lock_parent = _nearest_existing(folder.parent)
    if not os.access(lock_parent, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write {what} {folder}: {lock_parent} is not writable (the lock goes there)")


class OutputLock:
    """Hold ``<target>.lock`` exclusively while a command writes ``target`` (a file or a folder).

    ``wait=True`` waits for the holder to finish instead of refusing at once.
    """

    def __init__(self, target: Path, what: str = "--output", wait: bool = False):
        self.target = Path(target)
        self.path = self.target.with_name(self.target.name + ".lock")
        self.what = what
        self.wait = wait
        self._fd: int | None = None

    def __enter__(self) -> "OutputLock":
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"cannot write {self.what} {self.target}: {exc.strerror or exc}") from None
        while self._fd is None:
            self._fd = self._try_once()
        os.pwrite(self._fd, f"pid {os.getpid():<12}".encode(), 0)  # fixed width: no truncate (slow on ext4)
        return self

    def _try_once(self) -> int | None:
        """The descriptor holding the lock on the file the path names now, or None to retry."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise UsageError(f"cannot write {self.what} {self.target}: {exc.strerror or exc} ({self.path}); "
                             "choose a writable place") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if self.wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise UsageError(f"{self.what} {self.target} is being written by another run ({holder}); wait for "
                                 "it to finish or choose another output") from None
            raise UsageError(f"cannot lock {self.path}: {exc.strerror}") from None
        mine = os.fstat(fd)
        try:
            now = os.stat(self.path)
        except FileNotFoundError:
            now = None
        if now is None or (now.st_dev, now.st_ino) != (mine.st_dev, mine.st_ino):
            os.close(fd)  # the holder before us removed the file we locked: lock the new one
            return None
        return fd

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            try:
                os.unlink(self.path)  # while still holding it: the next holder checks the path (see _try_once)
            except OSError:
                pass
            os.close(self._fd)  # closing releases the lock
            self._fd = None


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _describe(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    entry: dict[str, Any] = {"bytes": size}
    if size <= HASH_LIMIT:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        entry["sha256"] = h.hexdigest()
    return entry


class _Set:
    """What both kinds of set share: the lock, the reserved meta, publish and abort."""

    def __init__(self, target: Path, what: str, meta: Path):
        self.target = Path(target)
        self.what = what
        self.meta_path = meta
        self._meta_temp = partial_path(meta)
        self._lock = OutputLock(self.target, what)
        self.published = False
        self.status: str | None = None

    # -- to be given by the kind ------------------------------------------------
    def _members(self) -> Iterator[tuple[Path, Path]]:
        """(temporary path, final path) of every member written so far."""
        raise NotImplementedError

    def _prepare(self) -> None: ...

    def _cleanup(self) -> None: ...

    # -- life cycle -------------------------------------------------------------
    def __enter__(self):
        self._lock.__enter__()
        try:
            self._prepare()
            with open(self._meta_temp, "wb") as f:  # the room for the meta, taken now
                f.write(b"\0" * META_RESERVE)
        except OSError as exc:
            self._abort()
            self._lock.__exit__(None, None, None)
            raise OutputError(f"cannot write {self.what} {self.target}: {exc.strerror or exc}") from None
        except BaseException:
            self._abort()
            self._lock.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            if not self.published:
                self._abort()
        finally:
            self._lock.__exit__(*exc)

    def _abort(self) -> None:
        for temp, _ in list(self._members()):
            temp.unlink(missing_ok=True)
        self._meta_temp.unlink(missing_ok=True)
        self._cleanup()

    def publish(self, status: str = "completed", **record: Any) -> dict:
        """Put the set in place: members flushed, the old meta removed, the members renamed,
        the new meta (``status`` and ``record``) last. Returns the meta written."""
        with signals.deferred(reraise=False):  # whole or not at all: a signal waits for the renames (the caller
            # or the front door then ends with its status)
            moves = list(self._members())
            for temp, _ in moves:
                _fsync(temp)
            meta = {**record, "status": status, "members": {self._name(final): _describe(temp)
                                                             for temp, final in moves},
                    "published": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            try:
                self._write_meta(meta)
            except OSError as exc:
                self._abort()
                raise OutputError(f"cannot write {self.meta_path}: {exc.strerror or exc}; the previous "
                                  f"{self.what} {self.target} is untouched") from None
            old = (read_meta(self.meta_path) or {}).get("members", {})
            self.meta_path.unlink(missing_ok=True)
            for temp, final in moves:
                final.parent.mkdir(parents=True, exist_ok=True)
                os.replace(temp, final)
            for name in old:
                stale = self._final(name)
                if stale is not None and self._name(stale) not in meta["members"] and stale.is_file():
                    stale.unlink()
            os.replace(self._meta_temp, self.meta_path)
            for folder in {final.parent for _, final in moves} | {self.meta_path.parent}:
                _fsync(folder)
            self._cleanup()
            self.published, self.status = True, status
        return meta

    def _write_meta(self, meta: dict) -> None:
        data = (json.dumps(meta, indent=2, default=str) + "\n").encode()
        fd = os.open(self._meta_temp, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            view = memoryview(data)
            while view:  # in place, into the room reserved at the start
                view = view[os.write(fd, view):]
            os.ftruncate(fd, len(data))
            os.fsync(fd)
        finally:
            os.close(fd)

    def _name(self, final: Path) -> str:
        raise NotImplementedError

    def _final(self, name: str) -> Path | None:
        raise NotImplementedError


class OutputFile(_Set):
    """The set of a file output ``a.csv``: ``a.csv``, ``a.csv.meta.json`` and named
    siblings (``a.csv.timing.json``). Write a member to :meth:`partial` (``""``: the
    data file itself); members not written are not part of the set."""

    def __init__(self, target: Path, what: str = "--output"):
        target = Path(target)
        super().__init__(target, what, meta_path(target))
        self._written: set[str] = set()

    def partial(self, member: str = "") -> Path:
        """Where to write ``member`` (``""``: the data; else a suffix such as ``timing.json``)."""
        self._written.add(member)
        final = self.final(member)
        return final.with_name(final.name + ".partial")

    def final(self, member: str = "") -> Path:
        return self.target if not member else sibling(self.target, member)

    def _prepare(self) -> None:
        self.target.parent.mkdir(parents=True, exist_ok=True)

    def _members(self):
        for member in sorted(self._written):
            final = self.final(member)
            temp = final.with_name(final.name + ".partial")
            if temp.exists():
                yield temp, final

    def _name(self, final: Path) -> str:
        return final.name

    def _final(self, name: str) -> Path | None:
        if "/" in name or name in ("", ".", ".."):
            return None
        path = self.target.with_name(name)
        return path if path.name.startswith(self.target.name) else None


class OutputFolder(_Set):
    """The set of a folder output ``DIR``: whatever is written into :attr:`staging`
    (``DIR/.partial-<pid>/``, subfolders included) plus ``DIR/meta.json``. Files in
    DIR that no set of ours wrote are left alone."""

    META = "meta.json"

    def __init__(self, folder: Path, what: str = "--out"):
        folder = Path(folder)
        super().__init__(folder, what, folder / self.META)
        self.staging = folder / f"{STAGING_PREFIX}{os.getpid()}"
        self._created = False

    def _prepare(self) -> None:
        self._created = not self.target.exists()
        self.target.mkdir(parents=True, exist_ok=True)
        for stale in self.target.glob(STAGING_PREFIX + "*"):  # a crashed run's (we hold the lock)
            shutil.rmtree(stale, ignore_errors=True)
        self.staging.mkdir()

    def _members(self):
        if not self.staging.is_dir():
            return
        for temp in sorted(p for p in self.staging.rglob("*") if p.is_file()):
            yield temp, self.target / temp.relative_to(self.staging)

    def _cleanup(self) -> None:
        with signals.deferred():  # a signal waits until the staging folder is gone
            shutil.rmtree(self.staging, ignore_errors=True)
        if self._created and not self.published:
            try:
                self.target.rmdir()  # made for this set and still empty
            except OSError:
                pass

    def _name(self, final: Path) -> str:
        return final.relative_to(self.target).as_posix()

    def _final(self, name: str) -> Path | None:
        parts = Path(name).parts
        if not parts or Path(name).is_absolute() or ".." in parts or name == self.META:
            return None
        return self.target / name
