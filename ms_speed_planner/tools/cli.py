"""
Command-line entry point ``ms-speed-planner``.

One subcommand per task; each has a ``_add_<name>(subparsers)`` that declares
its arguments and a ``_cmd_<name>(args) -> int`` that runs it.  The handlers
only parse, call the core functions and write files.

Subcommands
-----------
evaluate
    UniPG MSI and ISO 2631-1 MSI of a driven profile: a CSV with ``t_s,a_t_mps2,a_n_mps2`` (plan's
    profile.csv among them) or the odometry of a bag.
plan
    Whole-road speed plan with one cost (profile.csv, summary.json, profile.png).
sweep
    The five costs over a range of weights, with the paper's table and plots.
make-bag
    A recorded drive (Path + 20 Hz Odometry of a human-like driver) from a road file.
replay
    A recorded drive through the speed_planner node (open or closed loop); results to an MCAP bag.
demo
    The bundled Furka-pass drive in closed loop through the node (``make demo``).

Conventions of every subcommand
-------------------------------
- Inputs are ``--route FILE`` (a road: CSV, GPX or GeoJSON), ``--bag BAG`` (a recorded drive) or
  ``--profile FILE.csv`` (a driven profile); the output is ``--out``.  Old names (``evaluate
  --input/--output``, ``make-bag --rate-hz``, ``replay --rate``) still work for one release and
  print a note on stderr.
- An existing output is refused unless ``--force``, which replaces it once the new one is
  complete; the output location is checked before any work starts.  ``evaluate`` never
  overwrites its own input.
- Outputs appear whole or not at all (:mod:`ms_speed_planner.io.atomic`), with the permissions
  of the umask.
- Progress goes to stderr (:mod:`ms_speed_planner.tools.progress`): a bar on a terminal, a plain
  line every ``--progress-interval-s`` seconds otherwise, nothing with ``--quiet``.
- Exit codes: 0 done; 1 some runs of a sweep failed; 2 an error the user can fix (the message,
  ``ms-speed-planner: error: ...``, names the input; nothing is written); 130 interrupted by
  Ctrl-C *or SIGTERM* (one code for "interrupted, nothing half-written", as ``sweep`` and
  ``replay`` already had; a second Ctrl-C or SIGTERM exits at once, after removing the staging
  directories).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from ms_speed_planner import __version__
from ms_speed_planner.errors import MsSpeedPlannerError
from ms_speed_planner.io.atomic import remove_all_staging
from ms_speed_planner.processes import single_threaded_blas
from ms_speed_planner.tools.cmd_bags import (  # noqa: F401
    DEMO_BAG,
    DEMO_OVERRIDES,
    DEMO_ROUTE,
    DEMO_SECTION_M,
    _add_demo,
    _add_make_bag,
    _add_replay,
    demo_verdict,
)
from ms_speed_planner.tools.cmd_evaluate import _add_evaluate
from ms_speed_planner.tools.cmd_plan import _add_plan, _add_sweep
from ms_speed_planner.tools.options import (  # noqa: F401
    EXIT_INTERRUPTED,
    EXIT_USER_ERROR,
    PROG,
    CommandInterrupted,
    _signals,
)

# --- entry point -----------------------------------------------------------------------------------

_SUBCOMMANDS = (_add_evaluate, _add_plan, _add_sweep, _add_make_bag, _add_replay, _add_demo)
"""The ``_add_<name>`` function of every subcommand, in the order of ``--help``."""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``ms-speed-planner`` with all subcommands."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Motion-sickness-aware speed planning tools.",
        epilog="Exit codes: 0 done, 1 some sweep runs failed, 2 an error in the input or the output (nothing "
               "written), 130 interrupted by Ctrl-C or SIGTERM (nothing half-written; a second one exits at once).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def _os_error_message(exc: OSError) -> str:
    from ms_speed_planner.io.atomic import describe_os_error

    if exc.filename is not None:
        return describe_os_error(exc, Path(os.fsdecode(exc.filename)), "using")
    return f"{exc.strerror or exc}"


def main(argv: list[str] | None = None) -> int:
    """
    Run ``ms-speed-planner`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code.

    Returns 0 on success, 2 on an error the user can fix (message on stderr;
    bad arguments exit with 2 through argparse) and 130 when interrupted by
    Ctrl-C or SIGTERM (nothing is left half-written: the staging directories
    are removed on the way out, and by :func:`remove_all_staging` at the end).
    The process's BLAS runs on one thread from here on
    (:func:`ms_speed_planner.processes.single_threaded_blas`).
    """
    single_threaded_blas()
    signals = _signals   # the one instance the subcommands check
    signals.reset()
    signals.install()
    try:
        args = build_parser().parse_args(argv)
        return args.handler(args)
    except MsSpeedPlannerError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt as exc:
        print(signals.interrupted_message(getattr(exc, "signum", signals.received or signal.SIGINT)),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if signals.received is not None:   # an interrupt that a library turned into another exception
            print(signals.interrupted_message(signals.received), file=sys.stderr)
            return EXIT_INTERRUPTED
        if isinstance(exc, OSError):   # a file-system problem not caught where it happened
            print(f"{PROG}: error: {_os_error_message(exc)}", file=sys.stderr)
            return EXIT_USER_ERROR
        if isinstance(exc, MemoryError):
            print(f"{PROG}: error: out of memory (is an input too large?)", file=sys.stderr)
            return EXIT_USER_ERROR
        raise
    finally:
        remove_all_staging()
        signals.restore()


if __name__ == "__main__":
    sys.exit(main())

