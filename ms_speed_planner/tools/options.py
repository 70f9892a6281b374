"""
What every subcommand of ``ms-speed-planner`` shares: exit codes, signal handling and option helpers.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
import threading
from pathlib import Path

from ms_speed_planner.errors import ConfigError, InputError, MsSpeedPlannerError, OutputError
from ms_speed_planner.io.atomic import check_output, remove_all_staging

PROG = "ms-speed-planner"
EVALUATION_COLUMNS = ("h", "msi_pct", "msi_iso_pct")
"""Columns that ``evaluate`` appends: h [1], MSI [%], MSI_ISO [%]."""

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130
"""Exit code of a command stopped by Ctrl-C or SIGTERM (128 + SIGINT, for both)."""


# --- signals ---------------------------------------------------------------------------------------

class CommandInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a command (a KeyboardInterrupt, so every cleanup path treats it alike)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _Signals:
    """
    Ctrl-C and SIGTERM of one command.

    The first signal raises :class:`CommandInterrupted` at once, so that the
    staging context managers discard what was half-written on the way out.
    A library may swallow it (CasADi turns an exception raised inside a solve
    into a failed solve, and the planner then uses its fallback): so it is
    also remembered, and :meth:`check`, called between the planner's ticks
    and by every progress callback, raises it again.  A second signal exits
    at once (exit code 130) after :func:`remove_all_staging`.
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self.output: Path | None = None
        self.output_existed = False
        self._previous: dict[int, object] = {}

    def reset(self) -> None:
        """Forget a previous command's signal and output (main() runs one command per call)."""
        self.received = None
        self.output = None
        self.output_existed = False

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            remove_all_staging()
            try:
                os.write(2, f"\n{PROG}: {signal.Signals(signum).name} again: exiting at once\n".encode())
            finally:
                os._exit(EXIT_INTERRUPTED)
        self.received = signum
        raise CommandInterrupted(signum)

    def check(self) -> None:
        """Raise :class:`CommandInterrupted` if a signal came (and was swallowed on its way)."""
        if self.received is not None:
            raise CommandInterrupted(self.received)

    def will_write(self, path: Path, *, force: bool, create_parents: bool = True,
                   error: type[MsSpeedPlannerError] = OutputError, inputs=()) -> Path:
        """Check the output ``path`` before the work starts (:func:`check_output`) and name it in messages."""
        check_output(path, overwrite=force, create_parents=create_parents, error=error, inputs=inputs)
        self.output, self.output_existed = Path(path), os.path.lexists(path)
        return Path(path)

    def interrupted_message(self, signum: int | None) -> str:
        name = signal.Signals(signum).name if signum is not None else "interrupt"
        out = self.output
        if out is None:
            return f"{PROG}: interrupted ({name}); nothing was left half-written"
        if self.output_existed:
            return f"{PROG}: interrupted ({name}); {out} is left as it was"
        if os.path.lexists(out):
            return f"{PROG}: interrupted ({name}) after {out} was complete"
        return f"{PROG}: interrupted ({name}); nothing was written to {out}"


_signals = _Signals()
"""The signals of the running command (:func:`main` makes a new one each time)."""


# --- options ---------------------------------------------------------------------------------------

class _Aliased(argparse.Action):
    """An option with deprecated second names: using one prints a note on stderr."""

    def __init__(self, option_strings, dest, deprecated=(), **kwargs) -> None:
        self.deprecated = tuple(deprecated)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if option_string in self.deprecated:
            new = next(o for o in self.option_strings if o not in self.deprecated)
            print(f"{PROG}: note: {option_string} is deprecated and will be removed in the next release; "
                  f"use {new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of seconds")
    return value


def _nonnegative(text: str) -> float:
    """A number >= 0 (inf allowed: 'as fast as possible' where an option says so)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def _nonnegative_finite(text: str) -> float:
    value = _nonnegative(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value


_TOPIC = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def _topic_name(text: str) -> str:
    """A ROS 2 topic name, absolute or relative (tokens of letters, digits and _, not starting with a digit)."""
    if not _TOPIC.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a ROS topic name (tokens of letters, digits and _, "
                                         "not starting with a digit, separated by /)")
    return text


def _distinct_topics(**topics: str) -> None:
    """Raise InputError when two of the named topic options are the same topic."""
    seen: dict[str, str] = {}
    for option, topic in topics.items():
        if topic is None:
            continue
        key = "/" + topic.lstrip("/")
        if key in seen:
            raise InputError(f"--{seen[key].replace('_', '-')} and --{option.replace('_', '-')} are both {topic}: "
                             "each input needs its own topic")
        seen[key] = option


def _add_force_argument(p) -> None:
    p.add_argument("--force", action="store_true",
                   help="replace an existing output (once the new one is complete); without it an existing "
                        "output is an error")


def _add_progress_arguments(p) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    p.add_argument("--progress-interval-s", type=_positive_seconds, default=10.0, metavar="S",
                   help="seconds between progress lines when stderr is not a terminal (default: %(default)s)")


def _add_section_arguments(p, what: str) -> None:
    p.add_argument("--start-m", type=float, default=None, help=f"{what} the road from this arc length [m]")
    p.add_argument("--end-m", type=float, default=None,
                   help=f"{what} the road up to this arc length [m] (past the road's end: to its end)")


def _section(road, start_m: float | None, end_m: float | None):
    """
    Return ``(road or its slice, (start, end) or None)`` for ``--start-m/--end-m``.

    As ``sweep``: 0 <= start < end; an end past the road's end means the end.
    """
    for name, value in (("--start-m", start_m), ("--end-m", end_m)):
        if value is not None and not math.isfinite(value):
            raise ConfigError(f"{name} {value!r}: must be a finite arc length [m]")
    if start_m is None and end_m is None:
        return road, None
    full = road.length_m
    a = 0.0 if start_m is None else float(start_m)
    if a < 0.0 or a >= full or (end_m is not None and end_m <= a):
        raise ConfigError(f"--start-m {a:g} / --end-m {end_m if end_m is not None else full:g}: need 0 <= start "
                          f"< end and start < {full:.1f} m, the length of {road.source}")
    b = full if end_m is None else min(float(end_m), full)
    return road.slice(a, b), (a, b)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


