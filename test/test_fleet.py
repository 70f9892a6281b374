"""
Fleet sweeps on Dask (``ms-speed-planner sweep`` over many roads): keys, resume, tables, and real clusters.

The ``unit`` tests check the bookkeeping without a cluster (seconds).  The ``slow`` ones start real
processes: an embedded LocalCluster sweep as the reference, and a real ``dask scheduler`` with two
``dask worker`` processes on loopback; each kills what it started in its teardown.  Plans are made
deterministic by taking the wall-time limit out of the solves (solve_timeout_s, see
:data:`DETERMINISTIC`), so two runs of one key must agree to the last digit.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROUTES
from ms_speed_planner.config import PlannerConfig
from ms_speed_planner.errors import ConfigError, InputError
from ms_speed_planner.tools import cli
from ms_speed_planner.tools.fleet import (FLEET_COLUMNS, RunProgress, find_roads, plan_fleet, read_complete,
                                          run_key, split_resumable, write_fleet_outputs)
from ms_speed_planner.tools.sweep import sweep_runs


def _deterministic_override() -> str:
    """solve_timeout_s:=0.0 (no wall-time limit) once the config accepts it; until then 5 s, never reached
    by these short plans (median solve about 10-50 ms)."""
    try:
        PlannerConfig(solve_timeout_s=0.0)
    except ConfigError:
        return "solve_timeout_s:=5.0"
    return "solve_timeout_s:=0.0"


DETERMINISTIC = _deterministic_override()
TIMING_COLUMNS = ("solve_ms_median", "wall_time_s", "cpu_s")
"""Columns of table.csv that are measurements of this machine, not results."""
DASK = Path(sys.executable).with_name("dask")


def write_road(path: Path, source: str, start_m: float, end_m: float) -> Path:
    """Write part of a bundled road as an x_m,y_m CSV every 10 m."""
    from ms_speed_planner.io.road_files import load_road

    road = load_road(ROUTES / f"{source}.csv")
    x, y = road.position(np.linspace(start_m, end_m, int((end_m - start_m) / 10.0) + 1))
    path.write_text("x_m,y_m\n" + "\n".join(f"{a:.3f},{b:.3f}" for a, b in zip(x, y)) + "\n")
    return path


def read_table(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def results(rows: list[dict]) -> list[dict]:
    """The rows without the timing columns (what must agree to the last digit)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# --- unit: keys, layout, resume, table -------------------------------------------------------------

@pytest.fixture
def two_roads(tmp_path):
    a = tmp_path / "roads" / "north.csv"
    a.parent.mkdir()
    a.write_text("x_m,y_m\n0,0\n100,0\n200,10\n300,40\n")
    b = tmp_path / "roads" / "south.csv"
    b.write_text("x_m,y_m\n0,0\n0,100\n10,200\n40,300\n")
    return find_roads([a, b])


@pytest.mark.unit
def test_run_key_depends_on_road_bytes_slice_and_config_only(tmp_path, two_roads):
    base = PlannerConfig()
    north = two_roads[0]
    key = run_key(north.sha256, base)
    assert key == run_key(north.sha256, PlannerConfig())  # stable
    assert len(key) == 64
    copy = tmp_path / "elsewhere" / "north.csv"
    copy.parent.mkdir()
    copy.write_bytes(north.path.read_bytes())
    assert run_key(find_roads([copy])[0].sha256, base) == key  # the content counts, not the path
    assert run_key(north.sha256, base.replace(c_ms=31.0)) != key
    assert run_key(north.sha256, base.replace(susceptibility=0.5)) != key
    assert run_key(north.sha256, base, 0.0, 100.0) != key
    copy.write_text(copy.read_text() + "400,80\n")
    assert run_key(find_roads([copy])[0].sha256, base) != key


@pytest.mark.unit
def test_fleet_layout_names_every_run_once(two_roads):
    runs = sweep_runs({"min_time": [0.0], "adaptive": [10.0, 100.0]})
    fleet = plan_fleet(two_roads, runs, base=PlannerConfig(), susceptibilities=[0.5, 0.85])
    assert len(fleet) == 2 * 2 * 3
    assert [r.relpath for r in fleet[:6]] == [
        "runs/north/min_time-0-s0.5", "runs/north/adaptive-10-s0.5", "runs/north/adaptive-100-s0.5",
        "runs/north/min_time-0-s0.85", "runs/north/adaptive-10-s0.85", "runs/north/adaptive-100-s0.85"]
    assert fleet[2].config.c_ms == 100.0 and fleet[2].config.susceptibility == 0.5
    assert len({r.key for r in fleet}) == len(fleet)
    flat = plan_fleet(two_roads[:1], runs, base=PlannerConfig(), flat=True)
    assert [r.relpath for r in flat] == ["runs/min_time-0", "runs/adaptive-10", "runs/adaptive-100"]
    assert flat[0].row()["susceptibility"] == 0.85  # the config's, named in the table
    twice = plan_fleet(two_roads[:1], sweep_runs({"min_time": [0.0, 0.0], "ms": [0.1, 0.1]}), base=PlannerConfig())
    assert [r.relpath for r in twice] == ["runs/north/min_time-0", "runs/north/ms-0.1"]  # each value once
    with pytest.raises(ConfigError, match="min_time has no weight"):   # a weight it would silently drop
        sweep_runs({"min_time": [0.0, 5.0]})
    with pytest.raises(ConfigError, match="share the directory"):
        plan_fleet(two_roads, sweep_runs({"ms": [0.1, 0.1000001]}), base=PlannerConfig())
    with pytest.raises(ConfigError, match="susceptibility"):
        plan_fleet(two_roads, runs, base=PlannerConfig(), susceptibilities=[1.5])
    with pytest.raises(ConfigError, match="one road"):
        plan_fleet(two_roads, runs, base=PlannerConfig(), flat=True)


@pytest.mark.unit
def test_roads_are_found_and_bad_ones_named(tmp_path, two_roads):
    d = two_roads[0].path.parent
    (d / "meta.json").write_text("{}")  # metadata next to the roads, as in the bundled directory
    (d / "notes.txt").write_text("x")
    assert [r.name for r in find_roads(dirs=[d])] == ["north", "south"]
    assert [r.name for r in find_roads([d / "south.csv"], [d])] == ["south", "north"]  # named once
    with pytest.raises(InputError, match="no such road file"):
        find_roads([tmp_path / "missing.csv"])
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "north.gpx").write_text("<gpx/>")
    with pytest.raises(InputError, match="two roads are named 'north'"):
        find_roads(dirs=[d, tmp_path / "other"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no road files"):
        find_roads(dirs=[tmp_path / "empty"])
    with pytest.raises(InputError, match="not a directory"):
        find_roads(dirs=[tmp_path / "nowhere"])
    with pytest.raises(InputError, match="no road"):
        find_roads()


def _summary(run, msi=1.0, travel=100.0):
    return {"msi_max_pct": msi, "msi_iso_max_pct": msi / 2, "travel_time_s": travel, "msi_final_pct": msi,
            "solver_failures": 0, "ticks": 10, "solve_ms": {"median": 5.0}, "max_constraint_violation": 0.0,
            "distance_m": 500.0, "wall_time_s": 1.0, "route": run.road.name, "cost": run.cost,
            "sweep": {"key": run.key}}


@pytest.mark.unit
def test_resume_keeps_only_complete_runs_of_the_same_key(tmp_path, two_roads):
    out = tmp_path / "out"
    fleet = plan_fleet(two_roads, sweep_runs({"min_time": [0.0], "adaptive": [10.0, 100.0]}), base=PlannerConfig())
    # run 0 complete; run 1 complete for another key (the road or a parameter changed); run 2 killed
    # while staged (hidden .partial only); run 3 with a truncated summary (not possible through the
    # atomic writer, but must not count); the rest never started
    for i, key in ((0, fleet[0].key), (1, "0" * 64)):
        d = out / fleet[i].relpath
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({**_summary(fleet[i]), "sweep": {"key": key}}))
    staged = (out / fleet[2].relpath).parent / f".{Path(fleet[2].relpath).name}.99999.x.partial"
    (staged / Path(fleet[2].relpath).name).mkdir(parents=True)
    (out / fleet[3].relpath).mkdir(parents=True)
    (out / fleet[3].relpath / "summary.json").write_text('{"msi_max_pct": 1.')
    done, todo, stale = split_resumable(fleet, out)
    assert list(done) == [0] and todo == [1, 2, 3, 4, 5] and stale == 2
    assert read_complete(out / fleet[0].relpath, fleet[0].key)["sweep"]["key"] == fleet[0].key
    assert read_complete(out / fleet[0].relpath, fleet[1].key) is None


@pytest.mark.unit
def test_table_has_a_row_per_run_and_failed_runs_with_their_error(tmp_path, two_roads):
    fleet = plan_fleet(two_roads, sweep_runs({"min_time": [0.0], "adaptive": [10.0, 100.0]}), base=PlannerConfig(),
                       susceptibilities=[0.5, 0.85])
    rows = [run.row(_summary(run, msi=1.0 + i / 10, travel=100.0 + i)) for i, run in enumerate(fleet)]
    rows[4] = fleet[4].row(error="RoadError: north.csv: bad")
    out = tmp_path / "out"
    out.mkdir()
    written = write_fleet_outputs(rows, out, flat=False, profiles=False)
    table = read_table(out / "table.csv")
    assert tuple(table[0]) == FLEET_COLUMNS
    assert len(table) == len(fleet) and [r["route"] for r in table] == ["north"] * 6 + ["south"] * 6
    assert table[4]["error"] == "RoadError: north.csv: bad" and table[4]["msi_max_pct"] == ""
    assert table[5]["error"] == "" and float(table[5]["msi_max_pct"]) == rows[5]["msi_max_pct"]
    assert table[0]["weight"] == "" and table[1]["weight"] == "10.0" and table[1]["susceptibility"] == "0.5"
    assert "failed: RoadError" in (out / "table.md").read_text()
    for png in ("pareto/north.png", "pareto/south.png", "pareto_all.png", "pareto_iso_all.png"):
        assert (out / png).stat().st_size > 10_000 and out / png in written
    assert not list(out.rglob("*.partial"))
    # one road alone: the paper's comparison (no MSI curves without profiles)
    flat = tmp_path / "flat"
    flat.mkdir()
    write_fleet_outputs([r for r in rows if r["route"] == "north"], flat, flat=True, profiles=False)
    assert {p.name for p in flat.iterdir()} == {"table.csv", "table.md", "pareto.png", "pareto_iso.png"}


@pytest.mark.unit
def test_progress_is_plain_lines_off_a_terminal_and_silent_when_quiet():
    stream = io.StringIO()
    progress = RunProgress(3, mode="auto", stream=stream, interval_s=0.0)
    assert progress.mode == "lines"  # a StringIO is not a terminal
    for error in ("", "SolverError: x", ""):
        progress.advance({"run": "runs/a/ms-1", "error": error})
    progress.close()
    text = stream.getvalue()
    assert "\r" not in text
    assert "run runs/a/ms-1 failed (1 so far): SolverError: x" in text
    assert text.splitlines()[-1].startswith("sweep: 3 of 3 runs (100 %)") and "ETA 0:00" in text
    assert len(text.splitlines()) >= 4  # a line at every run (interval 0), the failure, the last line
    quiet = io.StringIO()
    progress = RunProgress(2, mode="off", stream=quiet)
    progress.advance({"run": "r", "error": "E: x"})
    progress.close()
    assert quiet.getvalue() == ""


@pytest.mark.unit
def test_bad_sweep_arguments_exit_2_before_any_work(tmp_path, capsys):
    road = tmp_path / "r.csv"
    road.write_text("x_m,y_m\n0,0\n100,0\n")
    out = tmp_path / "out"
    base = ["sweep", "--route", str(road), "--out", str(out)]
    for extra, message in ((["--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "--jobs"),
                           (["--costs", "ms", "--weights", "adaptive=1"], "not among --costs"),
                           (["--costs", "fastest"], "unknown cost"),
                           (["--susceptibility", "0.5,x"], "--susceptibility"),
                           (["--susceptibility", "2"], "susceptibility"),
                           (["--start-m", "100", "--end-m", "50"], "--start-m")):
        assert cli.main(base + extra) == 2
        assert message in capsys.readouterr().err
    assert cli.main(["sweep", "--out", str(out)]) == 2
    assert "--route" in capsys.readouterr().err
    assert cli.main(["sweep", "--route", str(tmp_path / "nope.csv"), "--out", str(out)]) == 2
    assert "no such road file" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_an_unreachable_scheduler_is_named(tmp_path, capsys):
    road = tmp_path / "r.csv"
    road.write_text("x_m,y_m\n0,0\n100,0\n")
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert cli.main(["sweep", "--route", str(road), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "--scheduler tcp://127.0.0.1:9: cannot connect to a Dask scheduler" in capsys.readouterr().err
    assert time.monotonic() - t0 < 30
    assert not (out / "table.csv").exists()


# --- slow: real clusters ---------------------------------------------------------------------------

SWEEP = ["--weights", "adaptive=10,100", "--param", DETERMINISTIC, "--no-plot", "--no-baselines"]
"""2 roads x 2 weights; each plan is 600 m, a few seconds (the baseline rows: test_baselines.py)."""


@pytest.fixture(scope="module")
def fleet_roads(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fleet_roads")
    write_road(d / "furka.csv", "alps_furka_pass_west", 1000.0, 1600.0)
    write_road(d / "a16.csv", "a16_e_baiano_avellino", 1000.0, 1600.0)
    return d


def sweep_command(roads: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "ms_speed_planner.tools.cli", "sweep", "--routes", str(roads), "--out", str(out),
            *SWEEP, *extra]


def run_sweep(roads: Path, out: Path, *extra: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(sweep_command(roads, out, *extra), capture_output=True, text=True, timeout=timeout,
                          start_new_session=True)


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_group_gone(pgid: int, timeout: float = 20.0) -> bool:
    """True once no process of the group is left (then nothing was left behind)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not group_alive(pgid):
            return True
        time.sleep(0.1)
    return False


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        pass
    wait_group_gone(proc.pid)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def complete_runs(out: Path) -> list[Path]:
    return sorted(out.glob("runs/*/*/summary.json"))


def visible_run_dirs(out: Path) -> list[Path]:
    """Run directories, without the hidden staging of runs that were being written."""
    return [p for p in out.glob("runs/*/*") if not p.name.startswith(".")]


def stamps(out: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(out)): (p.stat().st_ino, p.stat().st_mtime_ns) for p in complete_runs(out)}


@pytest.fixture(scope="module")
def reference(fleet_roads, tmp_path_factory) -> list[dict]:
    """The 2 x 2 sweep on the embedded LocalCluster (2 worker processes): the results to match."""
    out = tmp_path_factory.mktemp("reference") / "out"
    done = run_sweep(fleet_roads, out, "--jobs", "2")
    assert done.returncode == 0, done.stderr
    assert "embedded LocalCluster (2 workers)" in done.stderr
    rows = read_table(out / "table.csv")
    assert len(rows) == 4 and all(r["error"] == "" for r in rows)
    return rows


class DaskCluster:
    """A real ``dask scheduler`` and two ``dask worker`` processes on loopback, each in its own process group."""

    def __init__(self, log_dir: Path) -> None:
        self.procs: list[subprocess.Popen] = []
        self.log_dir = log_dir
        scheduler_file = log_dir / "scheduler.json"
        self.scheduler = self._start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0",
                                     "--no-dashboard", "--scheduler-file", str(scheduler_file))
        self.address = wait_for(lambda: scheduler_file.is_file() and json.loads(scheduler_file.read_text() or "{}")
                                .get("address"), 60, "the scheduler")
        self.workers = [self._start(f"worker{i}", "worker", self.address, "--nthreads", "1", "--nworkers", "1",
                                    "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}",
                                    "--death-timeout", "60") for i in range(2)]
        from distributed import Client

        with Client(self.address, timeout="30s", set_as_default=False) as client:
            client.wait_for_workers(2, timeout=120)

    def _start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")
        proc = subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            kill_group(proc)
        left = [p.pid for p in self.procs if group_alive(p.pid)]
        assert left == [], f"dask processes left behind: {left}"


@pytest.fixture
def dask_cluster(tmp_path):
    if not DASK.exists():
        pytest.fail(f"{DASK} not found: dask[distributed] is a pinned dependency (requirements.txt)")
    d = tmp_path / "cluster"
    d.mkdir()
    cluster = None
    try:
        cluster = DaskCluster(d)
        yield cluster
    finally:
        if cluster is not None:
            cluster.close()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_cluster_sweep_equals_the_embedded_one_to_the_last_digit(fleet_roads, reference, dask_cluster, tmp_path):
    out = tmp_path / "out"
    done = run_sweep(fleet_roads, out, "--scheduler", dask_cluster.address)
    assert done.returncode == 0, done.stderr
    assert f"on {dask_cluster.address} (2 workers)" in done.stderr
    rows = read_table(out / "table.csv")
    assert results(rows) == results(reference)
    assert {r["route"] for r in rows} == {"furka", "a16"} and {r["weight"] for r in rows} == {"10.0", "100.0"}
    for row in rows:
        summary = json.loads((out / row["run"] / "summary.json").read_text())
        assert summary["sweep"]["key"] == row["key"]
        assert (out / row["run"] / "profile.csv").is_file() and not (out / row["run"] / "profile.png").exists()
    for png in ("pareto_all.png", "pareto_iso_all.png", "pareto/furka.png", "pareto/a16.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_killed_worker_s_runs_are_redone_and_every_row_completes(fleet_roads, reference, dask_cluster, tmp_path):
    from distributed import Client

    out = tmp_path / "out"
    sweep = subprocess.Popen(sweep_command(fleet_roads, out, "--scheduler", dask_cluster.address),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        with Client(dask_cluster.address, timeout="30s", set_as_default=False) as client:
            victim_address = next(a for a, w in client.scheduler_info()["workers"].items() if w["name"] == "w0")

            def victim_busy():  # a run done, and one running (or queued) on w0
                running = client.processing(workers=[victim_address]).get(victim_address)
                return complete_runs(out) and running and tuple(running)

            in_flight = wait_for(victim_busy, 300, "a run on w0 after the first complete one")
            victim = dask_cluster.workers[0]
            os.killpg(victim.pid, signal.SIGKILL)  # the worker, nanny and all
            victim.wait(timeout=20)
            assert wait_group_gone(victim.pid)
        stdout, stderr = sweep.communicate(timeout=500)
    finally:
        kill_group(sweep)
    assert sweep.returncode == 0, stderr
    rows = read_table(out / "table.csv")
    assert results(rows) == results(reference)
    lost = [r for r in rows if any(k.startswith(f"ms-plan-{r['key'][:20]}-") for k in in_flight)]
    assert lost and all(r["error"] == "" for r in lost)  # the runs that were on the killed worker, redone


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_resume_after_a_kill_reruns_only_the_missing_runs(fleet_roads, reference, tmp_path):
    out = tmp_path / "out"
    sweep = subprocess.Popen(sweep_command(fleet_roads, out, "--jobs", "2"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for(lambda: complete_runs(out), 300, "the first run")
    finally:  # kill -9 the sweep and its local workers, mid-run
        kill_group(sweep)
    assert not group_alive(sweep.pid)
    kept = stamps(out)
    assert 1 <= len(kept) < 4, "the sweep ended before it was killed: nothing was tested"
    assert not (out / "table.csv").exists()
    for run_dir in visible_run_dirs(out):  # a visible run directory is a complete one
        assert read_complete(run_dir, json.loads((run_dir / "summary.json").read_text())["sweep"]["key"])
    done = run_sweep(fleet_roads, out, "--jobs", "2", "--resume")
    assert done.returncode == 0, done.stderr
    assert f"--resume: {len(kept)} of 4 runs complete, {4 - len(kept)} to run" in done.stderr
    assert f"({4 - len(kept)} run, {len(kept)} kept from a previous sweep, 0 failed)" in done.stdout
    after = stamps(out)
    assert len(after) == 4 and all(after[k] == v for k, v in kept.items())  # untouched
    assert results(read_table(out / "table.csv")) == results(reference)
    assert not list(out.rglob("*.partial"))  # the killed runs' staging was cleaned up when they were redone
    again = run_sweep(fleet_roads, out, "--jobs", "2", "--resume", "--quiet")
    assert again.returncode == 0 and "(0 run, 4 kept" in again.stdout and again.stderr.count("\n") <= 1


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ctrl_c_exits_130_and_leaves_only_whole_runs_and_no_processes(fleet_roads, tmp_path):
    out = tmp_path / "out"
    sweep = subprocess.Popen(sweep_command(fleet_roads, out, "--jobs", "2"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for(lambda: complete_runs(out), 300, "the first run")
        os.killpg(sweep.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
        stdout, stderr = sweep.communicate(timeout=60)
        gone = wait_group_gone(sweep.pid)
    finally:
        kill_group(sweep)
    assert sweep.returncode == 130, stderr
    assert "interrupted" in stderr and "--resume" in stderr and "Traceback" not in stderr
    assert gone, "processes of the sweep were left behind"
    assert not (out / "table.csv").exists()
    for run_dir in visible_run_dirs(out):
        assert (run_dir / "summary.json").is_file()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_failed_run_is_a_row_with_its_error_and_the_sweep_goes_on(fleet_roads, tmp_path):
    roads = tmp_path / "roads"
    roads.mkdir()
    (roads / "good.csv").write_bytes((fleet_roads / "a16.csv").read_bytes())
    (roads / "broken.csv").write_text("x_m,y_m\n0,0\n0,0\n")  # one point twice: not a road
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "ms_speed_planner.tools.cli", "sweep", "--routes", str(roads),
                           "--out", str(out), "--costs", "min_time", "--param", DETERMINISTIC, "--jobs", "1",
                           "--no-profile", "--no-baselines"], capture_output=True, text=True, timeout=280, start_new_session=True)
    assert done.returncode == 1, done.stderr
    rows = {r["route"]: r for r in read_table(out / "table.csv")}
    assert rows["good"]["error"] == "" and float(rows["good"]["travel_time_s"]) > 0
    assert rows["broken"]["error"].startswith("RoadError") and "broken.csv" in rows["broken"]["error"]
    assert "run runs/broken/min_time-0 failed (1 so far): RoadError" in done.stderr
    assert not (out / "runs" / "broken").exists()
    assert sorted(p.name for p in (out / "runs" / "good" / "min_time-0").iterdir()) == ["summary.json"]
