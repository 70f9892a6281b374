"""
Command-line entry point ``ms-speed-planner``.

One subcommand per task; each has a ``_add_<name>(subparsers)`` that declares
its arguments and a ``_cmd_<name>(args) -> int`` that runs it.  The handlers
only parse, call the core functions and write files.  Errors a user can cause
(:class:`~ms_speed_planner.errors.MsSpeedPlannerError`) are printed as
``ms-speed-planner: error: <message>`` with exit code 2.

Subcommands
-----------
evaluate
    UniPG MSI and ISO 2631-1 MSI of a driven profile CSV (``t_s,a_t_mps2,a_n_mps2``).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
from pathlib import Path

from ms_speed_planner import __version__
from ms_speed_planner.config import ISO_FILTER_NAMES
from ms_speed_planner.errors import InputError, MsSpeedPlannerError, ProfileError
from ms_speed_planner.evaluation import PROFILE_COLUMNS, evaluate_profile

PROG = "ms-speed-planner"
EVALUATION_COLUMNS = ("h", "msi_pct", "msi_iso_pct")
"""Columns that ``evaluate`` appends: h [1], MSI [%], MSI_ISO [%]."""


# --- CSV files -------------------------------------------------------------------------------------

def _read_csv(path: Path, kind: type[MsSpeedPlannerError] = ProfileError
              ) -> tuple[list[str], list[list[str]]]:
    """
    Read a comma-separated file with one header line into (header, rows of strings).

    Trailing blank lines are dropped; any other row must have as many cells as
    the header.  Rows are numbered from 1 after the header in messages.
    """
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            lines = list(csv.reader(fh))
    except FileNotFoundError:
        raise kind(f"{path}: no such file") from None
    except IsADirectoryError:
        raise kind(f"{path}: is a directory, not a CSV file") from None
    except UnicodeDecodeError:
        raise kind(f"{path}: not a UTF-8 text file") from None
    except csv.Error as exc:
        raise kind(f"{path}: not a valid CSV file ({exc})") from None
    except OSError as exc:
        raise kind(f"{path}: cannot read ({exc.strerror})") from None
    while lines and not lines[-1]:
        lines.pop()
    if not lines:
        raise kind(f"{path}: empty file (expected a header line)")
    header = [name.strip() for name in lines[0]]
    rows = lines[1:]
    for k, row in enumerate(rows, start=1):
        if len(row) != len(header):
            raise kind(f"{path}: row {k} has {len(row)} cell(s), the header has {len(header)}")
    return header, rows


def _column_index(path: Path, header: list[str], names,
                  kind: type[MsSpeedPlannerError] = ProfileError) -> list[int]:
    """Return the positions of the columns ``names``, or raise naming the missing or repeated ones."""
    missing = [n for n in names if n not in header]
    if missing:
        raise kind(f"{path}: missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    repeated = [n for n in names if header.count(n) > 1]
    if repeated:
        raise kind(f"{path}: column(s) {', '.join(repeated)} appear more than once")
    return [header.index(n) for n in names]


def _float_column(path: Path, rows: list[list[str]], index: int, name: str,
                  kind: type[MsSpeedPlannerError] = ProfileError) -> list[float]:
    """Return one column as floats, or raise naming the first cell that is not a number."""
    values = []
    for k, row in enumerate(rows, start=1):
        try:
            values.append(float(row[index]))
        except ValueError:
            raise kind(f"{path}: {name} in row {k} is not a number: {row[index]!r}") from None
    return values


def _write_csv_atomic(path: Path, header, rows) -> None:
    """
    Write a CSV file all or nothing: into a temporary file beside it, then ``os.replace``.

    On any failure the temporary file is removed and ``path`` is left as it was.
    """
    directory = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror})") from None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual permissions of a new file
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise InputError(f"{path}: cannot write ({exc.strerror})") from None
        raise


# --- evaluate --------------------------------------------------------------------------------------

def _add_evaluate(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="UniPG MSI and ISO 2631-1 MSI of a driven profile",
        description="Read a profile CSV with columns t_s [s], a_t_mps2 and a_n_mps2 [m/s^2] (other "
                    "columns are kept, in order) and write the same rows with h [1], msi_pct [%] "
                    "and msi_iso_pct [%] appended.")
    p.add_argument("--input", required=True, type=Path, metavar="PROFILE.csv", help="profile to evaluate")
    p.add_argument("--output", required=True, type=Path, metavar="OUT.csv",
                   help="file to write (replaced only once complete)")
    p.add_argument("--iso-filter", choices=ISO_FILTER_NAMES, default="exact",
                   help="Wf realisation of the ISO 2631-1 cross-check (default: %(default)s)")
    p.set_defaults(handler=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    header, rows = _read_csv(args.input)
    present = [n for n in EVALUATION_COLUMNS if n in header]
    if present:
        raise ProfileError(f"{args.input}: already has column(s) {', '.join(present)}; "
                           "evaluate the original profile")
    idx = _column_index(args.input, header, PROFILE_COLUMNS)
    t, a_t, a_n = (_float_column(args.input, rows, i, n) for i, n in zip(idx, PROFILE_COLUMNS))
    ev = evaluate_profile(t, a_t, a_n, iso_filter=args.iso_filter, source=str(args.input))
    # repr of a Python float is the shortest string that reads back to the same value
    added = zip(*(map(repr, a.tolist()) for a in (ev.h, ev.msi_pct, ev.msi_iso_pct)))
    _write_csv_atomic(args.output, header + list(EVALUATION_COLUMNS),
                      (row + list(extra) for row, extra in zip(rows, added)))
    print(f"duration {ev.duration_s:.1f} s, max MSI {ev.msi_max_pct:.2f} %, "
          f"max ISO MSI {ev.msi_iso_max_pct:.2f} %")
    return 0


# --- entry point -----------------------------------------------------------------------------------

_SUBCOMMANDS = (_add_evaluate,)
"""The ``_add_<name>`` function of every subcommand, in the order of ``--help``."""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``ms-speed-planner`` with all subcommands."""
    parser = argparse.ArgumentParser(prog=PROG, description="Motion-sickness-aware speed planning tools.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """
    Run ``ms-speed-planner`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code.

    Returns 0 on success and 2 on an error the user can fix (message on
    stderr); bad arguments exit with 2 through argparse.
    """
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except MsSpeedPlannerError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
