"""
The BLASFEO library under HPIPM: an AVX2 build where the machine has one.

CasADi's wheel ships HPIPM on a BLASFEO built for a generic x86-64 target (no
AVX, 4x4 kernels). The set-up (``make``, :mod:`ms_speed_planner.tools.blasfeo_setup`)
installs BLASFEO's AVX2/FMA build from a pinned wheel next to the venv's
libraries, under the soname that CasADi's ``libhpipm.so`` asks for. Loaded
into the process before HPIPM is, it is the one the dynamic linker binds HPIPM
to (what it saves: docs/performance.md, "BLASFEO for AVX2"). Results agree to
rounding, not bit for bit, with CasADi's own library.

The choice is made once per process, before the first HPIPM solver is built
(:func:`select`), and can be overridden by the environment variable
``MS_SPEED_PLANNER_BLASFEO``:

- ``auto`` (the default): the installed AVX2 build when the CPU has AVX2 and
  FMA, else CasADi's;
- ``casadi``: CasADi's own;
- a path: that library (it must be a BLASFEO with the soname ``libblasfeo.so.0``).
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from pathlib import Path

from ms_speed_planner.errors import ConfigError

__all__ = ["ENV_VAR", "INSTALLED_PATH", "REQUIRED_CPU_FLAGS", "in_use", "select"]

ENV_VAR = "MS_SPEED_PLANNER_BLASFEO"
INSTALLED_PATH = Path(sys.prefix) / "lib" / "ms_speed_planner" / "libblasfeo.so.0"
"""Where the set-up installs the AVX2 build (in the venv, beside the ROS libraries)."""
REQUIRED_CPU_FLAGS = ("avx2", "fma")

_lock = threading.Lock()
_selected: str | None = None


def _mapped(name: str) -> list[str]:
    """Paths of the shared objects mapped into this process whose file name starts with ``name``."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = {line.split(maxsplit=5)[-1] for line in maps.splitlines() if line.count(" ") >= 5}
    return sorted(p for p in paths if Path(p).name.startswith(name))


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def in_use() -> str | None:
    """
    Return the path of the BLASFEO library mapped into this process.

    Returns
    -------
    str or None
        The path, or None if no BLASFEO is loaded yet (or ``/proc`` cannot be read).
    """
    found = _mapped("libblasfeo")
    return found[0] if found else None


def select() -> str:
    """
    Load the BLASFEO that HPIPM is to use in this process, once; return its path.

    Call before the first HPIPM solver is built (:class:`~ms_speed_planner.core.rti.SqpSolver`
    does). Later calls return the first one's answer.

    Returns
    -------
    str
        The library's path, or ``"casadi"`` where CasADi's own is used (or the
        platform has no ``/proc`` to tell).

    Raises
    ------
    ConfigError
        If ``MS_SPEED_PLANNER_BLASFEO`` names a file that does not exist or
        cannot be loaded.
    """
    global _selected
    with _lock:
        if _selected is not None:
            return _selected
        choice = os.environ.get(ENV_VAR, "auto").strip() or "auto"
        path: Path | None = None
        if choice == "auto":
            if (sys.platform.startswith("linux") and INSTALLED_PATH.is_file()
                    and set(REQUIRED_CPU_FLAGS) <= _cpu_flags()):
                path = INSTALLED_PATH
        elif choice != "casadi":
            path = Path(choice).expanduser()
            if not path.is_file():
                raise ConfigError(f"{ENV_VAR}={choice!r}: no such file (expected 'auto', 'casadi' or the path "
                                  "of a BLASFEO library)")
        # once HPIPM is loaded it is bound to its BLASFEO: loading another would change nothing
        if path is not None and not _mapped("libhpipm"):
            try:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
            except OSError as exc:
                if choice != "auto":
                    raise ConfigError(f"{ENV_VAR}={choice!r}: cannot be loaded ({exc})") from exc
                path = None
        else:
            path = None
        _selected = str(path) if path is not None else "casadi"
        return _selected
