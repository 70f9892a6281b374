"""
``ms-speed-planner evaluate``: the UniPG and ISO 2631-1 MSI of a driven profile (a CSV or a bag's odometry).
"""

from __future__ import annotations

import argparse
import csv
import sys
from array import array
from pathlib import Path

from ms_speed_planner.config import ISO_FILTER_NAMES
from ms_speed_planner.core.evaluation import PROFILE_COLUMNS, evaluate_profile
from ms_speed_planner.errors import InputError, MsSpeedPlannerError, OutputError, ProfileError
from ms_speed_planner.io.atomic import write_csv_atomic
from ms_speed_planner.tools.options import (
    EVALUATION_COLUMNS,
    PROG,
    _add_force_argument,
    _Aliased,
    _same_file,
    _signals,
    _topic_name,
)

# --- CSV files -------------------------------------------------------------------------------------

class _CsvFile:
    """
    A comma-separated file with one header line, read row by row (twice if need be: nothing is kept).

    Trailing blank lines are dropped; any other row must have as many cells as
    the header.  Rows are numbered from 1 after the header in messages.
    """

    def __init__(self, path: Path, kind: type[MsSpeedPlannerError] = ProfileError) -> None:
        self.path, self.kind = path, kind
        self.header: list[str] = []
        rows = self.rows()   # the header (and the first row)
        next(rows, None)
        rows.close()

    def _open(self):
        path, kind = self.path, self.kind
        try:
            return open(path, newline="", encoding="utf-8-sig")
        except FileNotFoundError:
            raise kind(f"{path}: no such file") from None
        except IsADirectoryError:
            raise kind(f"{path}: is a directory, not a CSV file") from None
        except OSError as exc:
            raise kind(f"{path}: cannot read ({exc.strerror})") from None

    def rows(self):
        """Yield ``(row number, cells)`` of every data row."""
        path, kind = self.path, self.kind
        with self._open() as fh:
            reader = csv.reader(fh)
            try:
                first = next(reader, None)
                if first is not None and not first:  # a leading blank line: an empty file, unless more follows
                    if next((row for row in reader if row), None) is not None:
                        raise kind(f"{path}: the first line is blank (expected a header line)")
                    first = None
                if first is None:
                    raise kind(f"{path}: empty file (expected a header line)")
                self.header = [name.strip() for name in first]
                n = len(self.header)
                blank_after = None
                for k, row in enumerate(reader, start=1):
                    if not row:
                        if blank_after is None:
                            blank_after = k
                        continue
                    if blank_after is not None:
                        raise kind(f"{path}: row {blank_after} has 0 cell(s), the header has {n}")
                    if len(row) != n:
                        raise kind(f"{path}: row {k} has {len(row)} cell(s), the header has {n}")
                    yield k, row
            except UnicodeDecodeError:
                raise kind(f"{path}: not a UTF-8 text file") from None
            except csv.Error as exc:
                raise kind(f"{path}: not a valid CSV file (line {reader.line_num}: {exc})") from None
            except OSError as exc:
                raise kind(f"{path}: cannot read ({exc.strerror})") from None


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


def _float_columns(table: _CsvFile, indices: list[int], names) -> list[array]:
    """Return the columns at ``indices`` as float arrays, or raise naming the first cell that is not a number."""
    columns = [array("d") for _ in indices]
    pairs = list(zip(columns, indices, names))
    for k, row in table.rows():
        for values, i, name in pairs:
            try:
                values.append(float(row[i]))
            except ValueError:
                raise table.kind(f"{table.path}: {name} in row {k} is not a number: {row[i]!r}") from None
    return columns


def _check_finite_evaluation(ev, source: str) -> None:
    """Refuse an evaluation with a non-finite value (the models overflowed): name its first row."""
    import numpy as np

    bad = np.flatnonzero(~(np.isfinite(ev.h) & np.isfinite(ev.msi_pct) & np.isfinite(ev.msi_iso_pct)))
    if bad.size:
        raise ProfileError(f"{source}: the motion-sickness evaluation is not finite from row {bad[0] + 1} on "
                           f"({bad.size} row(s)); the accelerations are too large for the models")


# --- evaluate --------------------------------------------------------------------------------------

def _add_evaluate(subparsers) -> None:
    from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC

    p = subparsers.add_parser(
        "evaluate",
        help="UniPG MSI and ISO 2631-1 MSI of a driven profile (a CSV or a bag's odometry)",
        description="Evaluate the motion sickness of a driven profile and write its MSI series. --profile: a "
                    "CSV with columns t_s [s], a_t_mps2 and a_n_mps2 [m/s^2] (plan's profile.csv among them); "
                    "the same rows are written with h [1], msi_pct [%] and msi_iso_pct [%] appended (columns of "
                    "those names in the input are replaced; the other columns are kept, in order). --bag: the "
                    "odometry of a recorded drive (a_t = dv/dt, a_n = v * yaw rate), from departure to arrival; "
                    "written as t_s, s_m, v_mps, a_t_mps2, a_n_mps2, h, msi_pct, msi_iso_pct.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--profile", "--input", dest="profile", type=Path, metavar="PROFILE.csv", action=_Aliased,
                        deprecated=("--input",), help="profile CSV to evaluate (--input: the deprecated name)")
    source.add_argument("--bag", type=Path, metavar="BAG",
                        help="recorded drive: rosbag2 directory (MCAP or SQLite3) or a plain .mcap file")
    p.add_argument("--odom-topic", type=_topic_name, default=None,
                   help=f"with --bag: the nav_msgs/Odometry topic (default: {DEFAULT_ODOM_TOPIC})")
    p.add_argument("--out", "--output", dest="out", required=True, type=Path, metavar="OUT.csv", action=_Aliased,
                   deprecated=("--output",), help="CSV file to write (--output: the deprecated name)")
    _add_force_argument(p)
    p.add_argument("--iso-filter", choices=ISO_FILTER_NAMES, default="exact",
                   help="Wf realisation of the ISO 2631-1 cross-check (default: %(default)s)")
    p.set_defaults(handler=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    source = args.profile if args.profile is not None else args.bag
    if args.profile is not None and args.odom_topic is not None:
        raise InputError("--odom-topic reads a bag: it does not apply to --profile")
    if _same_file(args.out, source):
        raise OutputError(f"{args.out}: is the input; evaluate writes a new file (choose another --out)")
    _signals.will_write(args.out, force=args.force, create_parents=False, inputs=[source])
    if args.profile is not None:
        ev = _evaluate_csv(args.profile, args.out, iso_filter=args.iso_filter, force=args.force)
    else:
        from ms_speed_planner.interface import DEFAULT_ODOM_TOPIC

        ev = _evaluate_bag(args.bag, args.out, odom_topic=args.odom_topic or DEFAULT_ODOM_TOPIC,
                           iso_filter=args.iso_filter, force=args.force)
    print(f"duration {ev.duration_s:.1f} s, max MSI {ev.msi_max_pct:.2f} %, "
          f"max ISO MSI {ev.msi_iso_max_pct:.2f} %")
    return 0


def _evaluate_csv(path: Path, out: Path, *, iso_filter: str, force: bool):
    """
    Evaluate a profile CSV into ``out``, streaming: the input is read twice, only its three
    profile columns are held (as float arrays), and the output is written row by row.
    """
    import numpy as np

    table = _CsvFile(path)
    header = table.header
    idx = _column_index(path, header, PROFILE_COLUMNS)
    _column_index(path, header, [n for n in EVALUATION_COLUMNS if n in header])   # none repeated
    replaced = [header.index(n) for n in EVALUATION_COLUMNS if n in header]
    if replaced:
        print(f"{PROG}: note: {path} has column(s) {', '.join(header[i] for i in replaced)} already (a plan's "
              f"profile?): they are replaced by the new evaluation", file=sys.stderr)
    _signals.check()
    t, a_t, a_n = (np.frombuffer(c, dtype=float) if len(c) else np.zeros(0)
                   for c in _float_columns(table, idx, PROFILE_COLUMNS))
    ev = evaluate_profile(t, a_t, a_n, iso_filter=iso_filter, source=str(path))
    _check_finite_evaluation(ev, str(path))
    keep = [i for i in range(len(header)) if i not in replaced]
    n = t.size
    del t, a_t, a_n

    def rows():
        count = 0
        # repr of a Python float is the shortest string that reads back to the same value
        for (_, row), h, m, iso in zip(table.rows(), ev.h.tolist(), ev.msi_pct.tolist(), ev.msi_iso_pct.tolist()):
            count += 1
            yield ([row[i] for i in keep] if replaced else row) + [repr(h), repr(m), repr(iso)]
        if count != n:
            raise ProfileError(f"{path}: changed while it was evaluated ({count} rows, then {n})")

    write_csv_atomic(out, [header[i] for i in keep] + list(EVALUATION_COLUMNS), rows(), overwrite=force)
    return ev


def _evaluate_bag(bag: Path, out: Path, *, odom_topic: str, iso_filter: str, force: bool):
    """Evaluate the odometry of a bag (departure to arrival) into ``out``."""
    import numpy as np

    from ms_speed_planner.io.analysis import driven_motion
    from ms_speed_planner.io.bag import read_odometry

    odometry = read_odometry(bag, topic=odom_topic)
    _signals.check()
    motion = driven_motion(odometry, iso_filter=iso_filter, source=f"{bag}: {odom_topic}")
    ev = motion.evaluation
    _check_finite_evaluation(ev, f"{bag}: {odom_topic}")
    k0 = int(np.searchsorted(motion.t_s, ev.t_s[0]))
    w = slice(k0, k0 + ev.t_s.size)
    columns = (motion.t_s[w], motion.s_m[w], motion.v_mps[w], motion.a_t_mps2[w], motion.a_n_mps2[w], ev.h,
               ev.msi_pct, ev.msi_iso_pct)
    rows = zip(*(map(repr, c.tolist()) for c in columns))
    write_csv_atomic(out, ["t_s", "s_m", "v_mps", "a_t_mps2", "a_n_mps2", *EVALUATION_COLUMNS], rows,
                     overwrite=force)
    return ev


