"""
Sweeps of many roads, costs, weights and passenger groups on Dask distributed.

:func:`run_fleet` plans every (road, susceptibility, cost, weight) combination as one Dask task,
on an embedded :class:`distributed.LocalCluster` (one single-threaded worker process per core) or
on an existing cluster (``scheduler="tcp://host:8786"``).  Each task loads its road, runs
:func:`~ms_speed_planner.core.simulation.plan_route` and writes its run directory itself, all or
nothing (:func:`~ms_speed_planner.io.atomic.atomic_directory`); only the summary comes back to the
client, so the client's memory grows with the number of runs, not with the profiles.  On a cluster,
the output directory and the road files must therefore be visible to every worker at the same path
(a shared file system); this is checked before the sweep starts.

Layout of the output directory ``DIR``:

- ``runs/<route>/<cost>-<weight>[-s<susceptibility>]/``: ``summary.json`` (with the run's key), and
  unless ``profile=False`` ``profile.csv`` (and ``profile.png`` with ``plot=True``).  A sweep of one
  road given by itself (``flat=True``, the original ``sweep --route X``) leaves out ``<route>/``;
- ``table.csv``: one row per run (:data:`FLEET_COLUMNS`), a failed run with its error;
- ``table.md`` and the figures, written by :func:`write_fleet_outputs`.

Every run is keyed by :func:`run_key`, a hash of the road file's bytes, the road slice and the
effective configuration; with ``resume=True`` a run whose ``summary.json`` holds the same key is
not planned again.  A worker that dies is replaced and its task re-run by Dask (up to the
scheduler's ``distributed.scheduler.allowed-failures``, 3 by default); a run that raises (a bad
road, a solver that cannot be built) or that kills its worker too often becomes a row with its
error, and the sweep goes on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence, TextIO

from distributed.diagnostics.plugin import WorkerPlugin

from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.core.baselines import BASELINE_NAMES
from ms_speed_planner.errors import ConfigError, InputError, OutputError

ROAD_SUFFIXES = (".csv", ".gpx", ".geojson")
"""Road files that ``--routes DIR`` picks up (a ``.json`` GeoJSON road can be given with ``--route``)."""

KEY_FORMAT = 1
"""Version of the run key (:func:`run_key`); bump it when a change of the code changes results."""

FLEET_COLUMNS = ("route", "cost", "weight", "susceptibility", "msi_max_pct", "msi_iso_max_pct",
                 "travel_time_s", "msi_final_pct", "solver_failures", "ticks", "solve_ms_median",
                 "max_constraint_violation", "distance_m", "wall_time_s", "cpu_s", "run", "key", "error")
"""Columns of ``table.csv``: one row per run; ``run`` is the run directory relative to ``DIR``,
``error`` is empty for a run that completed (for a failed run the metrics are empty);
``wall_time_s`` is the plan's wall time, ``cpu_s`` the CPU time of loading the road and planning
on its worker (both measurements of the machine, not results)."""

METRIC_COLUMNS = ("msi_max_pct", "msi_iso_max_pct", "travel_time_s", "msi_final_pct", "solver_failures",
                  "ticks", "solve_ms_median", "max_constraint_violation", "distance_m", "wall_time_s", "cpu_s")

_PLAN_LOCK = threading.Lock()
"""One plan at a time per worker process (CasADi/IPOPT are not known to be thread-safe)."""


# --- roads and runs --------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RoadFile:
    """A road file of the sweep: its name (the file's stem), absolute path and SHA-256."""

    name: str
    path: Path
    sha256: str
    size: int


def road_file(path: str | os.PathLike) -> RoadFile:
    """
    Read and hash one road file (its content is parsed later, by the worker).

    Raises
    ------
    InputError
        The file is missing or unreadable.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: no such road file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory; give a road directory with --routes") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read the road file ({exc.strerror or exc})") from None
    return RoadFile(p.stem, p.resolve(), hashlib.sha256(data).hexdigest(), len(data))


def find_roads(files: Sequence[str | os.PathLike] = (), dirs: Sequence[str | os.PathLike] = ()) -> list[RoadFile]:
    """
    Return the roads of ``files`` and of every ``*.csv``, ``*.gpx`` and ``*.geojson`` in ``dirs``.

    Files come in the order given, then each directory's in name order; a file named twice is
    taken once.

    Raises
    ------
    InputError
        No road at all, a directory without roads, a missing file, or two roads with the same name
        (the run directories are named after the file's stem).
    """
    paths: list[Path] = [Path(f) for f in files]
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            raise InputError(f"--routes {d}: not a directory")
        found = sorted(p for p in d.iterdir() if p.suffix.lower() in ROAD_SUFFIXES and p.is_file())
        if not found:
            raise InputError(f"--routes {d}: no road files ({', '.join('*' + s for s in ROAD_SUFFIXES)}) in it")
        paths.extend(found)
    if not paths:
        raise InputError("sweep: no road; give --route FILE (repeatable) or --routes DIR")
    roads: list[RoadFile] = []
    seen: dict[str, Path] = {}
    for p in paths:
        road = road_file(p)
        if road.name in seen:
            if seen[road.name] == road.path:
                continue
            raise InputError(f"two roads are named {road.name!r}: {seen[road.name]} and {road.path}; "
                             "rename one (runs are stored under the file's stem)")
        seen[road.name] = road.path
        roads.append(road)
    return roads


def run_key(road_sha256: str, config: PlannerConfig, start_m: float | None = None,
            end_m: float | None = None, baseline: tuple[str, float] | None = None) -> str:
    """
    Return the key of one run: SHA-256 of the road file's hash, the slice and the effective config.

    Equal keys mean the same plan (the planner is deterministic once the solver is bounded by
    iterations, not wall time); any change to the road file or to a parameter changes the key.
    A baseline run (:mod:`ms_speed_planner.core.baselines`) adds its ``(name, weight)``.
    """
    doc = {"format": KEY_FORMAT, "road_sha256": road_sha256, "slice_m": [start_m, end_m],
           "config": dataclasses.asdict(config)}
    if baseline is not None:
        doc["baseline"] = [baseline[0], float(baseline[1])]
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class FleetRun:
    """
    One run of a fleet sweep: a road, a cost and weight, a passenger susceptibility.

    Attributes
    ----------
    road : RoadFile
    cost, weight : str, float
        As :class:`~ms_speed_planner.tools.sweep.SweepRun`.
    susceptibility : float or None
        Passenger susceptibility P of the run, or None for the configuration's value (then the
        directory name has no ``-s`` suffix).
    config : PlannerConfig
        The effective configuration.
    relpath : str
        Run directory relative to the output directory.
    key : str
        :func:`run_key`.
    """

    road: RoadFile
    cost: str
    weight: float
    susceptibility: float | None
    config: PlannerConfig
    relpath: str
    key: str

    def row(self, summary: Mapping | None = None, error: str = "") -> dict:
        """Return the table row of this run from its summary, or with ``error`` and no metrics."""
        row = {"route": self.road.name, "cost": self.cost,
               "weight": "" if self.cost in ("min_time", "human") else self.weight,
               "susceptibility": self.config.susceptibility, "run": self.relpath, "key": self.key, "error": error}
        for col in METRIC_COLUMNS:
            row[col] = ""
        if summary is not None:
            row.update({"msi_max_pct": summary["msi_max_pct"], "msi_iso_max_pct": summary["msi_iso_max_pct"],
                        "travel_time_s": summary["travel_time_s"], "msi_final_pct": summary["msi_final_pct"],
                        "solver_failures": summary["solver_failures"], "ticks": summary["ticks"],
                        "solve_ms_median": summary["solve_ms"]["median"],
                        "max_constraint_violation": summary["max_constraint_violation"],
                        "distance_m": summary["distance_m"], "wall_time_s": summary["wall_time_s"],
                        "cpu_s": summary.get("sweep", {}).get("cpu_s", "")})
        return row


def run_name(cost: str, weight: float, susceptibility: float | None = None) -> str:
    """Directory name of a run: ``<cost>-<weight>`` and ``-s<susceptibility>`` when one is swept."""
    name = f"{cost}-{weight:g}"
    return name if susceptibility is None else f"{name}-s{susceptibility:g}"


def plan_fleet(roads: Sequence[RoadFile], runs: Sequence, *, base: PlannerConfig,
               susceptibilities: Sequence[float] | None = None, start_m: float | None = None,
               end_m: float | None = None, flat: bool = False) -> list[FleetRun]:
    """
    Return every run of the sweep, road by road, then susceptibility, then ``runs`` order.

    ``runs`` are :class:`~ms_speed_planner.tools.sweep.SweepRun` (cost and weight); ``flat`` drops
    the ``<route>/`` level of the run directories (allowed for one road only).

    Raises
    ------
    ConfigError
        A susceptibility out of range, two runs with the same directory name, or ``flat`` with
        several roads.
    """
    if flat and len(roads) != 1:
        raise ConfigError("a flat run layout needs exactly one road")
    if susceptibilities is not None:
        if not susceptibilities:
            raise ConfigError("--susceptibility: give at least one value")
        for p in susceptibilities:
            if not (isinstance(p, (int, float)) and math.isfinite(p)):
                raise ConfigError(f"--susceptibility {p!r}: not a finite number")
            base.replace(susceptibility=float(p))  # range check, with the parameter's message
    out: list[FleetRun] = []
    names: dict[str, tuple] = {}
    for road in roads:
        for p in (susceptibilities if susceptibilities is not None else [None]):
            for r in runs:
                config = r.config(base)
                if p is not None:
                    config = config.replace(susceptibility=float(p))
                name = run_name(r.cost, r.weight, None if p is None else float(p))
                rel = f"runs/{name}" if flat else f"runs/{road.name}/{name}"
                ident = (r.cost, r.weight, p)
                if rel in names:
                    if names[rel] == ident:
                        continue  # the same run listed twice
                    raise ConfigError(f"two runs would share the directory {rel}: {names[rel]} and {ident}; "
                                      "use weights that differ in the first 6 digits")
                names[rel] = ident
                baseline = (r.cost, r.weight) if r.cost in BASELINE_NAMES else None
                out.append(FleetRun(road, r.cost, r.weight, None if p is None else float(p), config, rel,
                                    run_key(road.sha256, config, start_m, end_m, baseline=baseline)))
    return out


def read_complete(run_dir: str | os.PathLike, key: str) -> dict | None:
    """Return the summary of a complete run in ``run_dir`` with this key, else None."""
    try:
        summary = json.loads((Path(run_dir) / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("sweep", {}).get("key") != key:
        return None
    return summary


def split_resumable(fleet: Sequence[FleetRun], out_dir: str | os.PathLike
                    ) -> tuple[dict[int, dict], list[int], int]:
    """
    Split ``fleet`` into complete runs and runs to do.

    Returns
    -------
    done : dict
        Index into ``fleet`` -> the summary of its complete run directory.
    todo : list of int
        Indices of the runs without a complete directory of the same key.
    stale : int
        How many of ``todo`` have a complete directory of another key (road or config changed).
    """
    out = Path(out_dir)
    done, todo, stale = {}, [], 0
    for i, run in enumerate(fleet):
        summary = read_complete(out / run.relpath, run.key)
        if summary is not None:
            done[i] = summary
        else:
            todo.append(i)
            stale += (out / run.relpath / "summary.json").is_file()
    return done, todo, stale


# --- the task (runs on a worker) -------------------------------------------------------------------

def _spec(run: FleetRun, out_dir: Path, *, start_m, end_m, profile: bool, plot: bool) -> dict:
    """The task's argument: plain data only (the worker rebuilds the config)."""
    return {"road_path": str(run.road.path), "road_sha256": run.road.sha256, "route": run.road.name,
            "start_m": start_m, "end_m": end_m, "config": dataclasses.asdict(run.config),
            "cost": run.cost, "weight": run.weight, "susceptibility": run.susceptibility,
            "run_dir": str(out_dir / run.relpath), "key": run.key, "profile": profile, "plot": plot}


def execute_run(spec: Mapping) -> dict:
    """
    Plan one run and write its directory; return ``{"summary": ...}`` or ``{"error": "..."}``.

    Runs on a Dask worker.  Errors of the run itself are returned, not raised, so that Dask
    retries only what it should (a worker that died); KeyboardInterrupt and SystemExit pass.
    """
    try:
        with _PLAN_LOCK:
            summary = _plan_and_write(spec)
        return {"summary": summary}
    except Exception as exc:  # noqa: BLE001 - recorded in the table, the sweep goes on
        text = str(exc).strip() or repr(exc)
        return {"error": f"{type(exc).__name__}: {' '.join(text.split())}"}


def _plan_and_write(spec: Mapping) -> dict:
    from ms_speed_planner.core.simulation import plan_route
    from ms_speed_planner.io.road_files import load_road

    cpu0 = time.process_time()
    config = PlannerConfig(**spec["config"])
    path = Path(spec["road_path"])
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the road file on worker {socket.gethostname()} "
                         f"({exc.strerror or exc})") from None
    if hashlib.sha256(data).hexdigest() != spec["road_sha256"]:
        raise InputError(f"{path}: the road file changed after the sweep started (or differs on worker "
                         f"{socket.gethostname()})")
    road = load_road(path, smoothing_m=config.road_smoothing_m, max_gap_m=config.road_max_gap_m)
    if spec["start_m"] is not None or spec["end_m"] is not None:  # a road shorter than end_m: to its end
        road = road.slice(spec["start_m"] if spec["start_m"] is not None else 0.0,
                          min(spec["end_m"], road.length_m) if spec["end_m"] is not None else road.length_m)
    if spec["cost"] in BASELINE_NAMES:
        from ms_speed_planner.core.baselines import baseline_result

        result = baseline_result(road, spec["cost"], spec["weight"], config)
    else:
        result = plan_route(road, config)
    return write_run(result, spec, config, cpu_s=time.process_time() - cpu0)


def write_run(result, spec: Mapping, config: PlannerConfig, *, cpu_s: float | None = None) -> dict:
    """
    Write one run's directory all or nothing and return its summary (as read back from JSON).

    If the same run (same key) was committed meanwhile by another task, that one is kept.
    ``cpu_s`` is the CPU time of the worker process for loading the road and planning [s].
    """
    import csv

    from ms_speed_planner.io.atomic import atomic_directory
    from ms_speed_planner.io.results import PROFILE_COLUMNS, plan_summary, profile_table

    dest = Path(spec["run_dir"])
    summary = {**plan_summary(result, config=config, route=spec["route"]),
               **({"cost": spec["cost"], "baseline": _baseline_summary(result, spec)}
                  if spec["cost"] in BASELINE_NAMES else {}),
               "sweep": {"key": spec["key"], "road_file": spec["road_path"], "road_sha256": spec["road_sha256"],
                         "slice_m": [spec["start_m"], spec["end_m"]], "weight": spec["weight"],
                         "susceptibility": config.susceptibility, "host": socket.gethostname(),
                         "pid": os.getpid(), "cpu_s": cpu_s}}
    text = json.dumps(summary, indent=2) + "\n"
    try:
        with atomic_directory(dest, overwrite=True) as tmp:
            if spec["profile"]:
                with open(tmp / "profile.csv", "w", newline="", encoding="utf-8") as fh:
                    writer = csv.writer(fh, lineterminator="\n")
                    writer.writerow(PROFILE_COLUMNS)
                    writer.writerows([f"{v:.9g}" for v in row] for row in profile_table(result))
            (tmp / "summary.json").write_text(text, encoding="utf-8")
            if spec["profile"] and spec["plot"]:
                from ms_speed_planner.io.plotting import plot_plan

                plot_plan(result, tmp / "profile.png", title=f"{spec['route']}: {dest.name}")
    except OutputError:
        existing = read_complete(dest, spec["key"])
        if existing is None:
            raise
        return existing
    return json.loads(text)


def _baseline_summary(result, spec: Mapping) -> dict:
    """What summary.json records of a baseline run (it has no solves: its config is the sweep's base)."""
    from ms_speed_planner.core.baselines import baseline_jerk_max

    return {"name": spec["cost"], "lateral_cap_mps2": spec["weight"] if spec["cost"] == "lateral_cap" else None,
            "jerk_max_mps3": baseline_jerk_max(result),
            "note": "not a plan: a speed profile evaluated like one (ms_speed_planner.core.baselines)"}


def _worker_probe(probe: str) -> dict:
    """Run on each worker before a sweep: can it see the output directory, what does it run."""
    import casadi

    from ms_speed_planner import __version__

    return {"sees_output": Path(probe).is_file(), "host": socket.gethostname(),
            "ms_speed_planner": __version__, "casadi": casadi.__version__}


class _IgnoreSigint(WorkerPlugin):
    """Worker plugin of the embedded cluster: Ctrl-C is the client's to handle, not the workers'."""

    name = "ms-speed-planner-ignore-sigint"

    def setup(self, worker) -> None:
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:  # not the main thread of the worker process
            pass


# --- progress --------------------------------------------------------------------------------------

class RunProgress:
    """
    Progress over the runs of a sweep, on stderr: :class:`~ms_speed_planner.tools.progress.Progress`
    counted in runs, with the failed runs reported as they come.

    On a terminal a tqdm bar (runs done, ETA); otherwise a plain line (no carriage return) at
    most every ``interval_s`` seconds and one at the end; ``mode="off"`` prints nothing.

    Parameters
    ----------
    total : int
        Runs to do.
    mode : {"auto", "bar", "lines", "off"}
        "auto": a bar if ``stream`` is a terminal, else lines.
    """

    def __init__(self, total: int, *, mode: str = "auto", stream: TextIO | None = None,
                 interval_s: float = 30.0, label: str = "sweep") -> None:
        from ms_speed_planner.tools.progress import Progress

        self._progress = Progress(label, total, unit="runs", mode=mode, stream=stream, interval_s=interval_s,
                                  decimals=0)
        self.mode, self.total, self.done, self.failed, self.label = self._progress.mode, total, 0, 0, label
        self._progress.update(0)  # the clock starts with the sweep

    def note(self, text: str) -> None:
        """Print one message line without breaking the bar."""
        self._progress.write(text)

    def advance(self, row: Mapping) -> None:
        """Count one finished run (``row`` of the table)."""
        self.done += 1
        if row.get("error"):
            self.failed += 1
            self.note(f"{self.label}: run {row['run']} failed ({self.failed} so far): {row['error']}")
        self._progress.update(self.done)

    def tick(self) -> None:
        """Called every half second or so: lets lines mode print its periodic line."""
        self._progress.update(self.done)

    def close(self) -> None:
        self._progress.close(complete=self.done >= self.total)


# --- the engine ------------------------------------------------------------------------------------

@dataclasses.dataclass
class FleetResult:
    """Outcome of :func:`run_fleet`: one row per run (in the order of the runs) and counts."""

    rows: list[dict]
    ran: int
    resumed: int
    failed: int
    workers: int
    wall_time_s: float


class FleetInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) during a sweep; the runs completed so far are on disk, each complete."""

    def __init__(self, complete: int, total: int) -> None:
        super().__init__(f"{complete} of {total} runs complete")
        self.complete, self.total = complete, total


def default_workers() -> int:
    """Worker processes of the embedded cluster: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _start_local_cluster(n_workers: int):
    from distributed import Client, LocalCluster

    import dask

    # one task per worker thread at a time: a run takes seconds to minutes, so a second one queued on a
    # busy worker would only wait there while another worker may be idle at the end of the sweep
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster, set_as_default=False)
        # the workers share the terminal's process group: Ctrl-C is the client's to handle (it cancels the
        # tasks and stops the cluster), not theirs; also applied to workers that Dask restarts
        client.register_plugin(_IgnoreSigint(), name=_IgnoreSigint.name)
    except BaseException:
        cluster.close()
        raise
    return cluster, client


def check_scheduler_address(address: str) -> None:
    """Raise InputError unless ``address`` reads as a Dask scheduler address (``tcp://HOST:PORT``, ``HOST:PORT``)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    try:
        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except ValueError as exc:
        raise InputError(f"--scheduler {address!r}: not a scheduler address ({exc}); expected tcp://HOST:PORT") \
            from None


def _connect(address: str, out: Path, log: Callable[[str], None]):
    from distributed import Client

    check_scheduler_address(address)
    try:
        client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect to a Dask scheduler ({exc})") from None
    try:
        if not client.scheduler_info().get("workers"):
            log(f"sweep: waiting for workers to join {address}")
            client.wait_for_workers(1)
        probe = out / f".probe-{uuid.uuid4().hex}"
        probe.write_text("ms_speed_planner sweep probe\n")
        try:
            info = client.run(_worker_probe, str(probe))
        except Exception as exc:  # noqa: BLE001 - the workers' environment
            raise InputError(f"--scheduler {address}: the workers cannot run the sweep ({type(exc).__name__}: "
                             f"{exc}); install ms_speed_planner in the workers' environment") from None
        finally:
            probe.unlink(missing_ok=True)
        blind = sorted(w for w, i in info.items() if not i["sees_output"])
        if blind:
            raise InputError(f"--out {out}: not visible to worker(s) {', '.join(blind)}; the output directory "
                             "and the roads must be on a file system that the workers share, at the same path")
        from ms_speed_planner import __version__
        import casadi

        versions = {(i["ms_speed_planner"], i["casadi"]) for i in info.values()}
        if versions != {(__version__, casadi.__version__)}:
            log(f"sweep: warning: workers run ms_speed_planner/casadi {sorted(versions)}, this client "
                f"{__version__}/{casadi.__version__}; results may differ from a local run")
        threaded = sorted(w for w, i in client.scheduler_info()["workers"].items() if i.get("nthreads", 1) > 1)
        if threaded:
            log(f"sweep: warning: worker(s) {', '.join(threaded)} have several threads; each runs one plan "
                "at a time, so start workers with --nthreads 1 (and --nworkers N for N cores)")
    except BaseException:
        client.close()
        raise
    return client


def run_fleet(fleet: Sequence[FleetRun], out_dir: str | os.PathLike, *, start_m: float | None = None,
              end_m: float | None = None, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, profile: bool = True, plot: bool = True,
              progress: Callable[[int], RunProgress] | None = None,
              log: Callable[[str], None] | None = None,
              on_row: Callable[[dict], None] | None = None) -> FleetResult:
    """
    Run ``fleet`` (from :func:`plan_fleet`) on Dask and return the table rows; writes the run directories.

    Parameters
    ----------
    fleet : sequence of FleetRun
    out_dir : path-like
        Output directory (created if missing).
    start_m, end_m : float, optional
        Plan only this part of every road [m] (:meth:`~ms_speed_planner.core.road.Road.slice`).
    scheduler : str, optional
        Address of an existing Dask scheduler; default an embedded LocalCluster.
    workers : int, optional
        Worker processes of the embedded cluster (default :func:`default_workers`).
    resume : bool
        Keep the runs whose directory is complete with the same key.
    profile, plot : bool
        Write each run's profile.csv, and its profile.png.
    progress : callable, optional
        ``progress(total)`` -> a :class:`RunProgress` for the runs to do.
    log : callable, optional
        Receives one-line messages (default: stderr).
    on_row : callable, optional
        Called with each finished run's row.

    Raises
    ------
    FleetInterrupted
        On KeyboardInterrupt: the tasks are cancelled and the embedded cluster stopped; every
        run directory on disk is complete.
    InputError
        The scheduler cannot be reached, or its workers cannot see the output directory.
    """
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    out = Path(out_dir)
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create it ({exc.strerror or exc})") from None
    t0 = time.perf_counter()
    rows: list[dict | None] = [None] * len(fleet)
    if resume:
        done, todo, stale = split_resumable(fleet, out)
        for i, summary in done.items():
            rows[i] = fleet[i].row(summary)
        if done or stale:
            log(f"sweep: --resume: {len(done)} of {len(fleet)} runs complete, {len(todo)} to run"
                + (f" ({stale} whose road or parameters changed)" if stale else ""))
    else:
        todo = list(range(len(fleet)))
    n_workers = 0
    failed = 0
    if todo:
        cluster = None
        if scheduler is None:
            n = min(workers or default_workers(), len(todo))
            cluster, client = _start_local_cluster(n)
        else:
            client = _connect(scheduler, out, log)
        bar = None
        futures = {}
        interrupted = False
        try:
            n_workers = len(client.scheduler_info()["workers"])
            where = scheduler if scheduler is not None else "an embedded LocalCluster"
            log(f"sweep: {len(todo)} runs on {where} ({n_workers} worker{'s' if n_workers != 1 else ''})")
            bar = progress(len(todo)) if progress is not None else None
            for i in todo:
                run = fleet[i]
                fut = client.submit(execute_run, _spec(run, out, start_m=start_m, end_m=end_m, profile=profile,
                                                      plot=plot),
                                    key=f"ms-plan-{run.key[:20]}-{run.road.name}-{Path(run.relpath).name}",
                                    pure=False, priority=run.road.size)
                futures[fut] = i
            finished: queue.Queue = queue.Queue()
            for fut in futures:
                fut.add_done_callback(finished.put)  # called from another thread, in any outcome
            while futures:
                try:
                    fut = finished.get(timeout=0.5)
                except queue.Empty:
                    fut = None
                if fut is not None and fut in futures:
                    i = futures.pop(fut)
                    row = _row_of(fleet[i], fut)
                    fut.release()
                    rows[i] = row
                    failed += bool(row["error"])
                    if bar is not None:
                        bar.advance(row)
                    if on_row is not None:
                        on_row(row)
                if bar is not None:
                    bar.tick()
        except KeyboardInterrupt:
            interrupted = True
            if bar is not None:
                bar.close()
                bar = None
            try:
                client.cancel(list(futures), force=True)
            except Exception:  # noqa: BLE001 - the cluster is being torn down anyway
                pass
        finally:
            if bar is not None:
                bar.close()
            client.close()
            if cluster is not None:
                cluster.close()
        if interrupted:  # count on disk: runs may have been committed while the workers stopped
            complete = sum(read_complete(out / run.relpath, run.key) is not None for run in fleet)
            raise FleetInterrupted(complete, len(fleet))
    return FleetResult(rows=[r for r in rows if r is not None], ran=len(todo), resumed=len(fleet) - len(todo),
                       failed=failed, workers=n_workers, wall_time_s=time.perf_counter() - t0)


def _row_of(run: FleetRun, fut) -> dict:
    """The table row of a finished future (its result, or the error that ended it)."""
    if fut.status == "finished":
        result = fut.result()
        if "summary" in result:
            return run.row(result["summary"])
        return run.row(error=result["error"])
    if fut.status == "cancelled":
        return run.row(error="cancelled: the scheduler dropped the task (was it restarted?)")
    try:
        exc = fut.exception()
    except Exception as e:  # noqa: BLE001
        exc = e
    text = " ".join(str(exc).split()) or repr(exc)
    if type(exc).__name__ == "KilledWorker":
        text = f"{text} (the run's worker died each time it ran it: out of memory?)"
    return run.row(error=f"{type(exc).__name__}: {text}")


# --- the comparison outputs ------------------------------------------------------------------------

def _atomic_file(path: Path, write: Callable[[Path], None]) -> None:
    from ms_speed_planner.io.atomic import StagedOutput

    with StagedOutput(path, overwrite=True) as staged:
        write(staged.path)
        staged.commit()


def write_table(rows: Iterable[Mapping], path: str | os.PathLike) -> Path:
    """Write ``table.csv`` (:data:`FLEET_COLUMNS`) all or nothing; floats keep every digit."""
    from ms_speed_planner.io.atomic import write_csv_atomic

    return write_csv_atomic(path, FLEET_COLUMNS, ([r[c] for c in FLEET_COLUMNS] for r in rows), overwrite=True)


def ok_rows(rows: Iterable[Mapping]) -> list[Mapping]:
    """The rows of runs that completed."""
    return [r for r in rows if not r["error"]]


def write_fleet_outputs(rows: Sequence[Mapping], out_dir: str | os.PathLike, *, flat: bool,
                        profiles: bool = True) -> list[Path]:
    """
    Write ``table.csv``, ``table.md`` and the figures of a sweep; return what was written.

    Flat (one road): the comparison of :func:`~ms_speed_planner.tools.sweep.write_comparison`.
    Several roads: ``pareto/<route>.png`` per road, ``fronts_all.png`` (every road's front in a panel
    of one page) and ``pareto_all.png`` (max MSI against the extra travel time over each road's
    fastest run, every road in one figure), with ``pareto_iso_all.png`` the same for ISO 2631-1.
    """
    from ms_speed_planner.tools.sweep import comparison_markdown, write_comparison

    out = Path(out_dir)
    if flat:
        return write_comparison(rows, out, route=rows[0]["route"] if rows else "", profiles=profiles)
    from ms_speed_planner.io.plotting import plot_pareto_by_susceptibility, plot_pareto_network

    written = [write_table(rows, out / "table.csv")]
    routes = list(dict.fromkeys(r["route"] for r in rows))
    good = ok_rows(rows)
    sections = [f"# Cost comparison on {len(routes)} roads", ""]
    for route in routes:
        sections += comparison_markdown([r for r in rows if r["route"] == route], route=route, level=2) + [""]
    _atomic_file(out / "table.md", lambda p: p.write_text("\n".join(sections), encoding="utf-8"))
    written.append(out / "table.md")
    (out / "pareto").mkdir(exist_ok=True)
    for route in routes:
        sel = [r for r in good if r["route"] == route]
        if sel:
            path = out / "pareto" / f"{route}.png"
            _atomic_file(path, lambda p, sel=sel, route=route: plot_pareto_by_susceptibility(
                sel, p, title=f"{route}: max MSI against travel time"))
            written.append(path)
    if good:
        from ms_speed_planner.io.plotting import plot_fronts_by_road

        _atomic_file(out / "fronts_all.png", lambda p: plot_fronts_by_road(
            good, p, routes=[r for r in routes if any(g["route"] == r for g in good)],
            title=f"{len(routes)} roads: max MSI against travel time, every road's front"))
        written.append(out / "fronts_all.png")
        _atomic_file(out / "pareto_all.png", lambda p: plot_pareto_network(
            good, p, title=f"{len(routes)} roads: max MSI against extra travel time"))
        _atomic_file(out / "pareto_iso_all.png", lambda p: plot_pareto_network(
            good, p, key="msi_iso_max_pct", label="max MSI ISO 2631-1 [%]",
            title=f"{len(routes)} roads: ISO 2631-1 cross-check"))
        written += [out / "pareto_all.png", out / "pareto_iso_all.png"]
    return written
