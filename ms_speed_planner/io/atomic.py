"""
Outputs that appear all or nothing: the one staging helper of the package.

Every file or directory the tools write is built in a hidden staging
directory next to its destination (same file system) and renamed into place
only when complete, so a failed, interrupted or killed run never leaves a
half-written result that looks finished.  Staging directories are removed on
an error, on Ctrl-C and on SIGTERM (see :func:`remove_all_staging`); after a
SIGKILL they remain as ``.NAME.*.partial`` and the next run that writes the
same destination removes them.  New files and directories get the usual
permissions of the umask (``mkdtemp`` alone would give 0700).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Iterable, Iterator, Sequence

from ms_speed_planner.errors import MsSpeedPlannerError, OutputError

__all__ = ["StagedOutput", "atomic_directory", "check_output", "describe_os_error", "remove_all_staging",
           "write_csv_atomic"]

STAGING_SUFFIX = ".partial"

_live: set["StagedOutput"] = set()
_live_lock = threading.RLock()   # re-entrant: remove_all_staging() may run in a signal handler of the main thread


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_VERB = {"writing": "write", "creating": "create", "using": "use", "reading": "read"}


def describe_os_error(exc: OSError, path: Path, doing: str = "writing") -> str:
    """
    Return a message naming ``path`` for an OSError ("disk full writing ..." for ENOSPC).

    ``doing`` is a gerund: "writing", "creating", "using" or "reading".
    """
    if exc.errno == errno.ENOSPC:
        return f"disk full {doing} {path}"
    if exc.errno == errno.EDQUOT:
        return f"disk quota exceeded {doing} {path}"
    return f"{path}: cannot {_VERB.get(doing, doing)} it ({exc.strerror or exc})"


def check_output(destination: str | os.PathLike, *, overwrite: bool = False, create_parents: bool = True,
                 error: type[MsSpeedPlannerError] = OutputError,
                 inputs: Iterable[str | os.PathLike | None] = ()) -> Path:
    """
    Check, before any work starts, that ``destination`` can be written.

    Parameters
    ----------
    destination : path-like
        File or directory to be created.
    overwrite : bool
        An existing destination will be replaced (else it is an error).
    create_parents : bool
        Missing parent directories will be created (else they are an error).
    error : exception class
        Raised with the reason.
    inputs : iterable of path-like
        The command's input files (None entries are skipped): a destination
        that is one of them, or a directory holding one, is an error, also
        with ``overwrite`` (replacing it would delete the input).

    Returns
    -------
    pathlib.Path
        ``destination``.
    """
    dest = Path(destination)
    if os.path.lexists(dest):
        target = dest.resolve()
        for given in inputs:
            if given is None or not os.path.lexists(given):
                continue
            source = Path(given).resolve()
            if source == target or target in source.parents:
                what = "is" if source == target else "holds"
                raise error(f"{dest}: it {what} the input {given}; choose another output (replacing it would "
                            "delete the input)")
    if (dest.exists() or dest.is_symlink()) and not overwrite:
        raise error(f"{dest}: already exists; choose another output or pass --force to replace it")
    parent = dest.parent if str(dest.parent) else Path(".")
    if not create_parents and not parent.is_dir():
        raise error(f"{dest}: cannot write (no such directory {parent})")
    existing = parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise error(f"{dest}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise error(f"{dest}: cannot create it, {existing} is not writable")
    return dest


class StagedOutput:
    """
    A result directory or file that appears at its destination only when complete.

    Work happens in :attr:`path`, inside a hidden staging directory next to
    the destination; :meth:`commit` is one rename.  Use as a context
    manager: leaving it by an exception discards, unless :meth:`commit` was
    called.

    Parameters
    ----------
    destination : path-like
        Where the result goes.
    overwrite : bool
        Replace an existing destination at :meth:`commit` (else it must not exist).
    create_parents : bool
        Create missing parent directories (else they are an error).
    error : exception class
        Raised, with the reason, when the output cannot be made.
    """

    def __init__(self, destination: str | os.PathLike, *, overwrite: bool = False, create_parents: bool = True,
                 error: type[MsSpeedPlannerError] = OutputError) -> None:
        self.destination = check_output(destination, overwrite=overwrite, create_parents=create_parents,
                                        error=error)
        self.overwrite = overwrite
        self._error = error
        parent = self.destination.parent if str(self.destination.parent) else Path(".")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            _remove_stale(parent, self.destination.name)
            self._staging = Path(tempfile.mkdtemp(prefix=f".{self.destination.name}.{os.getpid()}.",
                                                  suffix=STAGING_SUFFIX, dir=parent))
        except OSError as exc:
            raise error(describe_os_error(exc, self.destination, "creating")) from None
        self.path = self._staging / self.destination.name
        self.committed = False
        with _live_lock:
            _live.add(self)

    def commit(self) -> Path:
        """Move the result into place (with the umask's permissions) and return its destination."""
        if not self.path.exists():
            raise self._error(f"{self.destination}: nothing was written")
        _apply_umask(self.path)
        if self.destination.exists() or self.destination.is_symlink():
            if not self.overwrite:
                self.discard()
                raise self._error(f"{self.destination}: appeared while the output was written; result discarded")
            # the old output goes into the staging directory (one rename, same file system) and is
            # removed with it: the destination is never a mix of the old and the new
            old = self._staging / f"{self.destination.name}.old"
            os.rename(self.destination, old)
            try:
                os.rename(self.path, self.destination)
            except BaseException:
                os.rename(old, self.destination)
                raise
        else:
            os.rename(self.path, self.destination)
        self.committed = True
        self.discard()
        return self.destination

    def discard(self) -> None:
        """Remove the staging directory and everything in it."""
        shutil.rmtree(self._staging, ignore_errors=True)
        with _live_lock:
            _live.discard(self)

    def __enter__(self) -> "StagedOutput":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            self.discard()
        if isinstance(exc, OSError) and not isinstance(exc, MsSpeedPlannerError):
            raise self._error(describe_os_error(exc, self.destination)) from None


def _apply_umask(path: Path) -> None:
    """Give ``path`` (and, for a directory, all it holds) the permissions of the umask."""
    mask = _umask()
    if path.is_dir():
        for root, dirs, files in os.walk(path):
            os.chmod(root, 0o777 & ~mask)
            for name in files:
                file = os.path.join(root, name)
                if not os.path.islink(file):   # chmod would change the link's target
                    os.chmod(file, 0o666 & ~mask)
    elif not path.is_symlink():
        os.chmod(path, 0o666 & ~mask)


def _remove_stale(parent: Path, name: str) -> None:
    """Remove staging directories of ``name`` left by a killed run (their process is gone)."""
    for stale in parent.glob(f".{name}.*{STAGING_SUFFIX}"):
        pid = stale.name[len(name) + 2:].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_all_staging() -> None:
    """Discard every staging directory of this process (called on SIGTERM and at exit)."""
    with _live_lock:
        live = list(_live)
    for staged in live:
        staged.discard()


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, overwrite: bool = False,
                     error: type[MsSpeedPlannerError] = OutputError) -> Iterator[Path]:
    """
    Yield a staging directory that becomes ``path`` when the block succeeds.

    Raises
    ------
    OutputError
        ``path`` exists and ``overwrite`` is false, or it cannot be written (the disk is full...).
    """
    with StagedOutput(path, overwrite=overwrite, error=error) as staged:
        staged.path.mkdir()
        yield staged.path
        staged.commit()


def write_csv_atomic(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence], *,
                     overwrite: bool = False, error: type[MsSpeedPlannerError] = OutputError) -> Path:
    """
    Write a CSV file all or nothing.

    Raises
    ------
    OutputError
        As :func:`atomic_directory`; ``path`` is left as it was.
    """
    with StagedOutput(path, overwrite=overwrite, create_parents=False, error=error) as staged:
        with open(staged.path, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)
        return staged.commit()
