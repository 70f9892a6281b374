"""
The node of a replay in its own process: started as ``ros2 run`` would, and never left behind.

The node runs in its own process group with a parent-death signal (Linux
``PR_SET_PDEATHSIG``) and a watchdog on the harness's pid
(``MS_SPEED_PLANNER_PARENT_PID``, checked by the node's ``main``), so that a
harness killed with SIGKILL does not leave it running on the domain.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any, Mapping

from ms_speed_planner.errors import ReplayError
from ms_speed_planner.interface import NODE_EXECUTABLE
from ms_speed_planner.processes import die_with_parent

PARENT_PID_ENV = "MS_SPEED_PLANNER_PARENT_PID"


def ros_value(value: Any) -> str:
    """Format a parameter value for ``--ros-args -p name:=value`` so that ROS reads back the same type."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in ".eEn") else text + ".0"
    return str(value)


def node_command(*, config_path: Path, overrides: Mapping[str, Any], remaps: Mapping[str, str],
                 executable: str | None = None) -> list[str]:
    """
    Return the command line that starts the node for a replay.

    The node's console script next to this interpreter (``ros2 run``'s
    executable), with ``--params-file``, ``-p`` per override and ``-r`` per remapping.
    """
    exe = executable or shutil.which(NODE_EXECUTABLE, path=str(Path(sys.executable).parent)) \
        or shutil.which(NODE_EXECUTABLE)
    if exe is None:
        raise ReplayError(f"cannot find the node executable {NODE_EXECUTABLE!r} next to {sys.executable} "
                          "or on PATH (is the package installed?)")
    cmd = [exe, "--ros-args", "--params-file", str(config_path)]
    for name, value in overrides.items():
        cmd += ["-p", f"{name}:={ros_value(value)}"]
    for name, target in remaps.items():
        cmd += ["-r", f"{name}:={target}"]
    return cmd


def split_cpus() -> tuple[set[int], set[int]] | None:
    """
    Return (the harness's CPUs, the node's CPU) for a lock-step replay, or None where they cannot be set.

    The node gets the last CPU this process may use and the harness's loop
    the others, so that neither wakes on the CPU whose caches the other just
    filled (docs/performance.md, "CPUs of their own").  None on a system
    without ``os.sched_setaffinity`` (not Linux) or with a single CPU.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    return set(cpus[:-1]), {cpus[-1]}


class NodeProcess:
    """
    The speed_planner node in a child process, its output in a log file.

    Parameters
    ----------
    cmd : list of str
        Command line (:func:`node_command`).
    log_path : pathlib.Path
        Where its output goes.
    cpus : set of int, optional
        CPUs the node runs on (:func:`split_cpus`); default: those of the harness.
    """

    def __init__(self, cmd: list[str], log_path: Path, *, cpus: set[int] | None = None) -> None:
        self.cmd = cmd
        self.log_path = log_path
        env = dict(os.environ)
        # the node runs the same code as the harness (matters for a source tree not yet reinstalled)
        root = str(Path(__file__).resolve().parents[3])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("PYTHONUNBUFFERED", "1")
        env[PARENT_PID_ENV] = str(os.getpid())
        self._log = open(log_path, "wb")
        self._log.write(("$ " + " ".join(cmd) + "\n").encode())
        self._log.flush()
        def in_child() -> None:
            die_with_parent()
            if cpus is not None:
                os.sched_setaffinity(0, cpus)

        try:
            self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                         stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=in_child)
        except OSError as exc:
            self._log.close()
            raise ReplayError(f"cannot start the node ({cmd[0]}): {exc.strerror}") from None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        """True while the node runs."""
        return self.proc.poll() is None

    def check(self) -> None:
        """Raise ReplayError, with the end of its log, if the node has exited."""
        if self.proc.poll() is not None:
            raise ReplayError(f"the node {NODE_EXECUTABLE} (pid {self.proc.pid}) exited with code "
                              f"{self.proc.returncode} during the replay:\n{self.log_tail()}")

    def log_tail(self, lines: int = 15) -> str:
        """Return the last lines of the node's output, indented."""
        try:
            self._log.flush()
            text = self.log_path.read_text(errors="replace").splitlines()
        except (OSError, ValueError):
            return "    (no node log)"
        return "\n".join("    " + line for line in text[-lines:])

    def stop(self) -> None:
        """Stop the node: SIGINT (its clean shutdown), then SIGTERM, then SIGKILL (idempotent, never raises)."""
        for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(timeout=wait)
            except (subprocess.TimeoutExpired, ProcessLookupError, PermissionError):
                continue
        if not self._log.closed:
            self._log.close()
