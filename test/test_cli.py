"""
The command line as a user meets it: bad inputs, outputs, signals, progress and one style.

Every bad input: exit code 2, a message naming the input, nothing written, no traceback.  Ctrl-C
and SIGTERM: exit code 130, nothing left behind.  Progress off a terminal: plain lines, no
carriage return.  One overwrite policy (``--force``), deprecated names with a note, and the
permissions of the umask.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner.core.evaluation import evaluate_profile
from ms_speed_planner.io import atomic
from ms_speed_planner.tools import cli
from ms_speed_planner.tools.progress import Progress

pytestmark = [pytest.mark.unit, pytest.mark.timeout(120)]

ROUTE = cli.DEMO_ROUTE                           # alps_furka_pass_west.csv, 10.3 km
SHORT = ("--start-m", "7450", "--end-m", "7550")  # 100 m with part of a hairpin: a plan of a few seconds
SECTION = ("--start-m", "7450", "--end-m", "7650")
EXE = [sys.executable, "-m", "ms_speed_planner.tools.cli"]


def run(*args: str, timeout: float = 120, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*EXE, *args], capture_output=True, text=True, timeout=timeout, **kwargs)


def fails(capsys, args, *expected: str, names: str | None = None) -> str:
    """main(args) is a clean user error: exit code 2, the message names ``names`` and has ``expected``."""
    assert cli.main(list(args)) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert "Traceback" not in err and captured.out == ""
    last = err.strip().splitlines()[-1]
    assert last.startswith("ms-speed-planner: error: "), err
    if names is not None:
        assert names in last, last
    for text in expected:
        assert text in last, last
    return last


def no_staging(directory: Path) -> bool:
    return not [p for p in directory.rglob(".*") if p.name.endswith(atomic.STAGING_SUFFIX)]


@pytest.fixture(scope="module")
def planned(tmp_path_factory) -> Path:
    """A plan of 100 m of the Furka pass road (its profile.csv is evaluated below)."""
    out = tmp_path_factory.mktemp("plan") / "plan"
    assert cli.main(["plan", "--route", str(ROUTE), *SHORT, "--out", str(out), "--no-plot", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """make-bag of 200 m of the Furka pass road (the hairpin), odometry on /vehicle/odom."""
    out = tmp_path_factory.mktemp("bag") / "drive"
    assert cli.main(["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(out), "--odom-topic",
                     "/vehicle/odom"]) == 0
    return out


# --- bad road files ----------------------------------------------------------------------------------

def _deep_geojson(path: Path) -> None:
    path.write_text("[" * 100_000 + "]" * 100_000)


def _long_digits_geojson(path: Path, digits: int) -> None:
    path.write_text(json.dumps({"type": "LineString", "coordinates": [[8.0, 46.0], [8.001, 46.0]]})
                    .replace("8.001", "1" * digits))


@pytest.mark.parametrize(("name", "write", "expected"), [
    ("deep.geojson", _deep_geojson, "nested too deeply"),
    ("digits.geojson", lambda p: _long_digits_geojson(p, 400), "coordinate 1: '111111111111111111111111'... "
                                                               "(400 characters) is too large for a float"),
    ("digits5000.geojson", lambda p: _long_digits_geojson(p, 5000), "a number of more than"),
    ("digits.csv", lambda p: p.write_text(f"x_m,y_m\n0,0\n{'9' * 400},0\n"),
     "line 3: column 'x_m' holds '999999999999999999999999'... (400 characters), a number too large"),
    ("digits.gpx", lambda p: p.write_text(f'<gpx><trk><trkseg><trkpt lat="46" lon="8"/><trkpt lat="46" '
                                          f'lon="{"9" * 400}"/></trkseg></trk></gpx>'),
     "trkpt 1: lon holds '999999999999999999999999'... (400 characters)"),
    ("slow.csv", lambda p: p.write_text("x_m,y_m,speed_limit_mps\n0,0,10\n100,0,0.5\n200,0,10\n"),
     "line 3: speed limit 0.5 m/s is below the planner's lowest speed v_min_mps = 1 m/s"),
])
def test_plan_refuses_a_bad_road_file(tmp_path, capsys, monkeypatch, name, write, expected):
    import ms_speed_planner.core.simulation as simulation

    monkeypatch.setattr(simulation, "plan_route", lambda *a, **k: pytest.fail("planned a bad road"))
    road = tmp_path / name
    write(road)
    out = tmp_path / "out"
    fails(capsys, ["plan", "--route", str(road), "--out", str(out)], expected, names=f"error: {road}: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_a_speed_limit_below_v_min_is_accepted_once_v_min_is_lowered(tmp_path, capsys, monkeypatch):
    """The refusal says what to do (lower v_min_mps), and doing it works."""
    import ms_speed_planner.core.simulation as simulation

    road = tmp_path / "slow.csv"
    road.write_text("x_m,y_m,speed_limit_mps\n0,0,10\n100,0,0.5\n200,0,10\n")
    last = fails(capsys, ["plan", "--route", str(road), "--out", str(tmp_path / "o")], "--param v_min_mps:=0.5")
    called = []
    monkeypatch.setattr(simulation, "plan_route", lambda road, config, **k: called.append(config) or 1 / 0)
    with pytest.raises(ZeroDivisionError):
        cli.main(["plan", "--route", str(road), "--out", str(tmp_path / "o"), "--param", "v_min_mps:=0.5"])
    assert called and called[0].v_min_mps == 0.5, last


@pytest.mark.parametrize(("extra", "expected"), [
    (("--start-m", "-5"), "--start-m -5"),
    (("--start-m", "200", "--end-m", "100"), "need 0 <= start < end"),
    (("--start-m", "20000"), "start < 10255"),
    (("--end-m", "nan"), "--end-m nan: must be a finite arc length"),
])
def test_bad_sections_are_named(tmp_path, capsys, extra, expected):
    fails(capsys, ["plan", "--route", str(ROUTE), "--out", str(tmp_path / "o"), *extra], expected)
    fails(capsys, ["make-bag", "--route", str(ROUTE), "--out", str(tmp_path / "b"), *extra], expected)
    assert list(tmp_path.iterdir()) == []


def test_the_output_is_checked_before_the_work(tmp_path, capsys, monkeypatch):
    import ms_speed_planner.core.simulation as simulation
    import ms_speed_planner.io.road_files as road_files

    monkeypatch.setattr(simulation, "plan_route", lambda *a, **k: pytest.fail("planned"))
    monkeypatch.setattr(road_files, "load_road", lambda *a, **k: pytest.fail("read the road"))
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    fails(capsys, ["plan", "--route", str(ROUTE), "--out", str(blocker / "plan")], "is not a directory",
          names=str(blocker / "plan"))
    existing = tmp_path / "done"
    existing.mkdir()
    for command in (["plan", "--route", str(ROUTE)], ["make-bag", "--route", str(ROUTE)],
                    ["replay", "--bag", str(tmp_path / "no_bag")], ["demo"]):
        fails(capsys, [*command, "--out", str(existing)], "already exists", "--force", names=str(existing))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done", "file.txt"]


def test_force_never_deletes_the_input(tmp_path, capsys, monkeypatch):
    """--out naming the input, or a directory holding it, is refused even with --force; the input stays."""
    import ms_speed_planner.core.simulation as simulation

    monkeypatch.setattr(simulation, "plan_route", lambda *a, **k: pytest.fail("planned"))
    road = tmp_path / "in" / "road.csv"
    road.parent.mkdir()
    road.write_bytes(ROUTE.read_bytes())
    for command, out, word in ((["plan", "--route", str(road)], road, "is the input"),
                               (["plan", "--route", str(road)], road.parent, "holds the input"),
                               (["make-bag", "--route", str(road)], road.parent, "holds the input"),
                               (["replay", "--bag", str(road.parent)], road.parent, "is the input"),
                               (["evaluate", "--profile", str(road)], road.parent, "holds the input"),
                               (["sweep", "--route", str(road)], road.parent, "holds the input")):
        fails(capsys, [*command, "--out", str(out), "--force"], word, names=str(out))
    assert road.read_bytes() == ROUTE.read_bytes()


def test_sweep_refuses_an_existing_output_and_bad_options_before_the_work(tmp_path, capsys):
    out = tmp_path / "sweep"
    (out / "runs").mkdir(parents=True)
    base = ["sweep", "--route", str(ROUTE), "--quiet"]
    fails(capsys, [*base, "--out", str(out)], "already exists", "--resume", "--force")
    fresh = ["--out", str(tmp_path / "fresh")]
    fails(capsys, [*base, *fresh, "--weights", "min_time=1,5"], "min_time has no weight")
    fails(capsys, [*base, *fresh, "--scheduler", "notaurl"], "not a scheduler address")
    fails(capsys, [*base, *fresh, "--start-m", "nan"], "--start-m nan")
    fails(capsys, [*base, *fresh, "--start-m", "99999"], "beyond the end")
    fails(capsys, [*base, *fresh, "--resume", "--force"], "choose one")
    assert not (tmp_path / "fresh").exists() and sorted(p.name for p in out.iterdir()) == ["runs"]


def test_options_checked_before_the_work(tmp_path, capsys):
    """Topics, durations and parameter files: a clean error naming the option, nothing written."""
    config = tmp_path / "utf16.yaml"
    config.write_bytes(b"\xff\xfeplanner")
    fails(capsys, ["plan", "--route", str(ROUTE), "--out", str(tmp_path / "p"), "--config", str(config)],
          "not UTF-8", names=str(config))
    fails(capsys, ["plan", "--route", str(ROUTE), "--out", str(tmp_path / "p"), "--config", str(tmp_path)],
          "is a directory", names=str(tmp_path))
    fails(capsys, ["plan", "--route", str(ROUTE), "--out", str(tmp_path / "p"), "--budget-method", "weight"],
          "belong to --msi-target")
    fails(capsys, ["evaluate", "--profile", str(config), "--out", str(tmp_path / "e.csv"), "--odom-topic", "/odom"],
          "does not apply to --profile")
    bag = ["--bag", str(tmp_path / "no_bag"), "--out", str(tmp_path / "r")]
    fails(capsys, ["replay", *bag, "--path-topic", "/odom"], "--path-topic and --odom-topic are both /odom")
    fails(capsys, ["make-bag", "--route", str(ROUTE), "--out", str(tmp_path / "b"), "--odom-topic", "/path"],
          "--path-topic and --odom-topic are both /path")
    for args, expected in ((["make-bag", "--route", str(ROUTE), "--out", str(tmp_path / "b"), "--path-topic", "bad!"],
                            "is not a ROS topic name"),
                           (["replay", *bag, "--closed-loop", "--max-duration-s", "nan"], "positive number"),
                           (["replay", *bag, "--replay-speed", "-1"], "must be >= 0")):
        with pytest.raises(SystemExit) as exc:
            cli.main(args)
        assert exc.value.code == 2 and expected in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["utf16.yaml"]


# --- a full disk ---------------------------------------------------------------------------------------

class _FullDisk(io.StringIO):
    def write(self, text):
        raise OSError(errno.ENOSPC, "No space left on device")


def test_plan_on_a_full_disk_says_so_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    import ms_speed_planner.io.results as results

    real_open = open

    def full_open(path, mode="r", *args, **kwargs):
        return _FullDisk() if "w" in mode else real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(results, "open", full_open, raising=False)
    out = tmp_path / "plan"
    fails(capsys, ["plan", "--route", str(ROUTE), *SHORT, "--out", str(out), "--no-plot", "--quiet"],
          f"disk full writing {out}")
    assert list(tmp_path.iterdir()) == []


def _unshare_works() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=4k tmpfs /mnt"],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _unshare_works(), reason="needs unshare -rm and tmpfs mounts (a private mount namespace)")
@pytest.mark.parametrize("command", ["plan", "evaluate", "make-bag"])
def test_a_really_full_disk(tmp_path, planned, command):
    """A 4-KiB tmpfs in a private mount namespace: ENOSPC from the kernel, not from a mock."""
    disk = tmp_path / "disk"
    disk.mkdir()
    out = disk / "out"
    args = {"plan": ["plan", "--route", str(ROUTE), *SHORT, "--no-plot", "--quiet"],
            "evaluate": ["evaluate", "--profile", str(planned / "profile.csv")],
            "make-bag": ["make-bag", "--route", str(ROUTE), *SECTION]}[command]
    script = (f"mount -t tmpfs -o size=4k tmpfs {disk} && {' '.join(map(str, EXE))} {' '.join(args)} --out {out}; "
              f"rc=$?; ls -A {disk}; exit $rc")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"disk full writing {out}" in proc.stderr or f"disk full creating {out}" in proc.stderr, proc.stderr
    assert proc.stdout.strip() == ""   # nothing left on the disk, not even a staging directory


# --- make-bag ------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("extra", "expected"), [
    (("--odom-rate-hz", "1e9"), "--odom-rate-hz 1e+09: the odometry rate must be in [0.1, 1000] Hz"),
    (("--rate-hz", "1e9"), "--odom-rate-hz 1e+09"),
    (("--odom-rate-hz", "1000", "--v-max-mps", "5"), "--odom-rate-hz 1000: the 2"),   # 2.1 M messages
    (("--start-time-s", "1e20"), "--start-time-s 1e+20: the "),
    (("--start-time-s", "0"), "--start-time-s 0: the bag's start time must be > 0 s"),
    (("--path-spacing-m", "1e-6"), "--path-spacing-m 1e-06: 10256 m of road would be 10,25"),
    (("--path-period-s", "1e-3"), "--path-period-s 0.001: the "),
    (("--v-max-mps", "1e-9"), "--v-max-mps 1e-09: must be in [0.5, 100]"),
    (("--a-lat-max-mps2", "1e-300"), "--a-lat-max-mps2 1e-300: must be in [0.05, 50]"),
])
def test_make_bag_refuses_a_bag_too_large_or_out_of_time(tmp_path, capsys, extra, expected):
    """Refused before the allocation (--odom-rate-hz 1e9 on this road was a 470 GiB array), in seconds."""
    out = tmp_path / "bag"
    t0 = time.monotonic()
    last = fails(capsys, ["make-bag", "--route", str(ROUTE), "--out", str(out), *extra], expected)
    if extra[0] == "--start-time-s" and extra[1] != "0":
        assert "drive would end after 2147483647 s since the epoch (2038-01-19T03:14:07Z)" in last
    if extra[0] == "--path-period-s":
        assert "Path messages, more than 100,000" in last
    assert time.monotonic() - t0 < 10.0
    assert list(tmp_path.iterdir()) == []


def test_deprecated_names_work_with_a_note(tmp_path, capsys):
    out = tmp_path / "bag"
    assert cli.main(["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(out), "--rate-hz", "10"]) == 0
    err = capsys.readouterr().err
    assert "--rate-hz is deprecated" in err and "use --odom-rate-hz" in err
    from ms_speed_planner.io.bag import read_odometry

    assert np.allclose(np.diff(read_odometry(out).t_ns), 100_000_000)   # 10 Hz
    args = cli.build_parser().parse_args(["replay", "--bag", "b", "--out", "o", "--rate", "0"])
    assert args.replay_speed == 0.0 and "--rate is deprecated" in capsys.readouterr().err
    args = cli.build_parser().parse_args(["evaluate", "--input", "a.csv", "--output", "b.csv"])
    assert (args.profile, args.out) == (Path("a.csv"), Path("b.csv"))
    err = capsys.readouterr().err
    assert "--input is deprecated" in err and "--output is deprecated" in err


# --- evaluate --------------------------------------------------------------------------------------------

def _profile_csv(path: Path, a_t: np.ndarray, *, dt: float = 0.1) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t_s", "a_t_mps2", "a_n_mps2"])
        for k, a in enumerate(a_t):
            w.writerow([repr(k * dt), repr(float(a)), "0.0"])


def test_evaluate_refuses_accelerations_that_overflow_the_models(tmp_path, capsys):
    a = np.zeros(100)
    a[50] = 1e300
    inp, out = tmp_path / "huge.csv", tmp_path / "out.csv"
    _profile_csv(inp, a)
    fails(capsys, ["evaluate", "--profile", str(inp), "--out", str(out)],
          "a_t_mps2 in row 51 is 1e+300 m/s^2, beyond +-1e+06 m/s^2", names=f"error: {inp}: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge.csv"]


def test_evaluate_refuses_a_non_finite_result(tmp_path, capsys, monkeypatch):
    """Whatever the cause: a NaN in the series is an error naming the row, never rows of NaN and exit code 0."""
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    _profile_csv(inp, np.sin(np.arange(100) * 0.1))

    def nan_evaluation(*args, **kwargs):
        import dataclasses

        ev = evaluate_profile(*args, **kwargs)   # read-only arrays: a changed copy
        msi = np.array(ev.msi_pct)
        msi[40:] = np.nan
        return dataclasses.replace(ev, msi_pct=msi)

    import ms_speed_planner.tools.cmd_evaluate as cmd_evaluate

    monkeypatch.setattr(cmd_evaluate, "evaluate_profile", nan_evaluation)
    fails(capsys, ["evaluate", "--profile", str(inp), "--out", str(out)],
          "the motion-sickness evaluation is not finite from row 41 on (60 row(s))", names=f"error: {inp}: ")
    assert not out.exists()


def test_evaluate_takes_the_profile_of_a_plan(tmp_path, capsys, planned):
    out = tmp_path / "msi.csv"
    assert cli.main(["evaluate", "--profile", str(planned / "profile.csv"), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "replaced by the new evaluation" in captured.err
    assert captured.out.startswith("duration ")
    plan = np.genfromtxt(planned / "profile.csv", delimiter=",", names=True)
    again = np.genfromtxt(out, delimiter=",", names=True)
    assert again.dtype.names == plan.dtype.names        # the same columns, in the same order
    for name in ("t_s", "s_m", "v_mps", "a_t_mps2"):
        np.testing.assert_array_equal(again[name], plan[name])
    # the plan's MSI again, from its own rounded (9 digits) profile
    for name in ("h", "msi_pct", "msi_iso_pct"):
        np.testing.assert_allclose(again[name], plan[name], rtol=1e-5, atol=1e-9 * plan[name].max())
    assert plan["msi_pct"].max() > 0.01
    # never its own input, not even with --force
    fails(capsys, ["evaluate", "--profile", str(out), "--out", str(out), "--force"], "is the input",
          names=str(out))


def test_evaluate_takes_a_bag(tmp_path, capsys, bag):
    from ms_speed_planner.io.analysis import driven_motion
    from ms_speed_planner.io.bag import read_odometry

    out = tmp_path / "msi.csv"
    fails(capsys, ["evaluate", "--bag", str(bag), "--out", str(out)], "/odom", names=str(bag))
    assert cli.main(["evaluate", "--bag", str(bag), "--odom-topic", "/vehicle/odom", "--out", str(out)]) == 0
    summary = capsys.readouterr().out
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["t_s", "s_m", "v_mps", "a_t_mps2", "a_n_mps2", "h", "msi_pct", "msi_iso_pct"]
    data = np.genfromtxt(out, delimiter=",", names=True)
    motion = driven_motion(read_odometry(bag, topic="/vehicle/odom"))
    ev = motion.evaluation
    np.testing.assert_array_equal(data["t_s"], ev.t_s)       # departure to arrival
    np.testing.assert_array_equal(data["msi_pct"], ev.msi_pct)
    assert data["v_mps"][0] < 0.1 and data["v_mps"].max() > 5.0 and data["s_m"][-1] > 190.0
    assert f"max MSI {ev.msi_max_pct:.2f} %" in summary and ev.msi_max_pct > 0.0
    # the recorded drive's MSI is that of the driver's exact profile over the same trip (the odometry
    # gives a_t as dv/dt of the 20-Hz speed and a_n as v * yaw rate)
    from ms_speed_planner.core.driver import human_drive
    from ms_speed_planner.io.road_files import load_road

    exact = human_drive(load_road(ROUTE).slice(7450.0, 7650.0))
    trip = (exact.t_s >= ev.t_s[0] - 1e-9) & (exact.t_s <= ev.t_s[-1] + 1e-9)
    assert trip.sum() == ev.t_s.size
    reference = evaluate_profile(exact.t_s[trip], exact.a_t_mps2[trip], exact.a_n_mps2[trip])
    assert ev.msi_max_pct == pytest.approx(reference.msi_max_pct, rel=0.02)
    assert ev.msi_iso_max_pct == pytest.approx(reference.msi_iso_max_pct, rel=0.02)


def test_evaluate_streams_its_input(tmp_path):
    """Memory beyond the models' own is a small part of the file (it was about 13 x the file: every cell kept)."""
    n = 40_000
    rng = np.random.default_rng(1)
    t = np.arange(n) * 0.05
    a_t, a_n = rng.normal(0, 0.5, n), rng.normal(0, 1.0, n)
    inp, out = tmp_path / "wide.csv", tmp_path / "out.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t_s", "a_t_mps2", "a_n_mps2", *(f"note{k}" for k in range(6))])
        for k in range(n):
            w.writerow([repr(float(t[k])), repr(float(a_t[k])), repr(float(a_n[k])),
                        *(f"cell {k} {j}" for j in range(6))])
    size = inp.stat().st_size
    tracemalloc.start()
    try:
        evaluate_profile(t, a_t, a_n)
        models = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        assert cli.main(["evaluate", "--profile", str(inp), "--out", str(out)]) == 0
        whole = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert whole - models < 0.5 * size, (whole, models, size)
    assert sum(1 for _ in open(out)) == n + 1


# --- overwrite policy and --force -------------------------------------------------------------------------

def test_plan_refuses_an_existing_output_unless_forced(tmp_path, capsys):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    fails(capsys, ["plan", "--route", str(ROUTE), *SHORT, "--out", str(out)], "already exists", "--force")
    assert (out / "mine.txt").read_text() == "keep me"
    assert cli.main(["plan", "--route", str(ROUTE), *SHORT, "--out", str(out), "--force", "--quiet",
                     "--no-plot"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["profile.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["section_m"] == [7450.0, 7550.0]
    assert no_staging(tmp_path) and sorted(p.name for p in tmp_path.iterdir()) == ["plan"]


def test_make_bag_refuses_an_existing_output_unless_forced(tmp_path, capsys, bag):
    out = tmp_path / "drive.mcap"
    out.write_text("not a bag")
    fails(capsys, ["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(out)], "already exists")
    assert out.read_text() == "not a bag"
    assert cli.main(["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(out), "--force"]) == 0
    from ms_speed_planner.io.bag import bag_info

    assert bag_info(out).topics["/odom"].count == bag_info(bag).topics["/vehicle/odom"].count
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap"]


def test_replay_and_demo_pass_force_through(tmp_path, capsys, monkeypatch):
    import ms_speed_planner.ros.replay as replay_module
    from ms_speed_planner.errors import ReplayError

    calls = []

    def fake_replay(**kwargs):
        calls.append(kwargs)
        raise ReplayError("stop here")

    monkeypatch.setattr(replay_module, "replay", fake_replay)
    out = tmp_path / "out"
    out.mkdir()
    assert cli.main(["replay", "--bag", str(cli.DEMO_BAG), "--out", str(out), "--force", "--quiet"]) == 2
    assert cli.main(["demo", "--out", str(out), "--force", "--quiet"]) == 2
    assert [c["force"] for c in calls] == [True, True] and all(callable(c["progress"]) for c in calls)
    assert calls[1]["closed_loop"] is True and calls[1]["replay_speed"] == 0.0
    assert "stop here" in capsys.readouterr().err


# --- permissions -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("umask", [0o027, 0o002], ids=["027", "002"])
def test_outputs_follow_the_umask(tmp_path, planned, umask):
    bag_dir, table = tmp_path / "bag", tmp_path / "msi.csv"

    def with_umask():
        os.umask(umask)

    for args in (["make-bag", "--route", str(ROUTE), *SECTION, "--out", str(bag_dir)],
                 ["evaluate", "--profile", str(planned / "profile.csv"), "--out", str(table)]):
        proc = run(*args, preexec_fn=with_umask)
        assert proc.returncode == 0, proc.stderr
    assert bag_dir.stat().st_mode & 0o777 == 0o777 & ~umask          # not mkdtemp's 0700
    for f in bag_dir.iterdir():
        assert f.stat().st_mode & 0o777 == 0o666 & ~umask, f
    assert table.stat().st_mode & 0o777 == 0o666 & ~umask


# --- Ctrl-C and SIGTERM --------------------------------------------------------------------------------------

def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


@pytest.mark.parametrize(("sig", "solver"), [(signal.SIGINT, "sqp"), (signal.SIGINT, "ipopt"),
                                             (signal.SIGTERM, "sqp")], ids=["SIGINT-sqp", "SIGINT-ipopt", "SIGTERM-sqp"])
def test_a_signal_stops_plan_within_a_second(tmp_path, sig, solver):
    """The whole Furka road (45 s or more of planning): stopped mid-road, exit code 130, nothing left."""
    out, log = tmp_path / "plan", tmp_path / "stderr.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen([*EXE, "plan", "--route", str(ROUTE), "--out", str(out), "--progress-interval-s",
                                 "0.2", "--param", f"solver:={solver}"], stdout=subprocess.PIPE, stderr=err,
                                text=True)
        try:
            _wait_for(lambda: log.read_text().count("plan adaptive:") >= 3, 60.0, "the plan's progress lines")
            sent = time.monotonic()
            proc.send_signal(sig)
            stdout, _ = proc.communicate(timeout=30)
            elapsed = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    stderr = log.read_text()
    assert proc.returncode == 130, stderr
    assert elapsed < 3.0, elapsed        # about a second, on a loaded machine
    assert f"interrupted ({signal.Signals(sig).name}); nothing was written to {out}" in stderr
    assert "Traceback" not in stderr and stdout == ""
    assert "\r" not in stderr
    assert list(tmp_path.iterdir()) == [log]


def test_an_interrupt_swallowed_inside_a_solve_is_raised_at_the_next_tick(tmp_path, capsys, monkeypatch):
    """CasADi turns an exception inside a solve into a failed solve; the next tick's progress call raises it."""
    import ms_speed_planner.core.simulation as simulation

    ticks = []

    def plan_route(road, config, *, progress=None, **kwargs):
        try:
            signal.raise_signal(signal.SIGINT)     # Ctrl-C during a solve ...
        except KeyboardInterrupt:
            pass                                   # ... which the solver swallows
        for k in range(1, 100):
            ticks.append(k)
            progress(k, 100.0)                     # the plan goes on: the next tick ends it
        pytest.fail("the interrupt was lost")

    monkeypatch.setattr(simulation, "plan_route", plan_route)
    out = tmp_path / "plan"
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert cli.main(["plan", "--route", str(ROUTE), *SHORT, "--out", str(out), "--quiet"]) == 130
    assert ticks == [1]
    assert f"interrupted (SIGINT); nothing was written to {out}" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before   # handlers put back


def test_sigterm_removes_the_staging_directory(tmp_path):
    """make-bag at 1 kHz writes for seconds inside its staging directory: SIGTERM then, and nothing is left."""
    out = tmp_path / "drive"
    proc = subprocess.Popen([*EXE, "make-bag", "--route", str(ROUTE), *SECTION, "--odom-rate-hz", "1000",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: list(tmp_path.glob(".drive.*.partial/.drive.*.partial/drive/*.mcap")), 60.0,
                  "the bag being written")
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert f"interrupted (SIGTERM); nothing was written to {out}" in stderr and "Traceback" not in stderr
    assert list(tmp_path.iterdir()) == []


def test_a_second_signal_exits_at_once_and_removes_the_staging(tmp_path):
    """A command stuck in its cleanup: the second Ctrl-C exits with 130 there and then, staging removed."""
    script = textwrap.dedent(f"""
        import sys, time
        from ms_speed_planner.io.atomic import StagedOutput
        from ms_speed_planner.tools import cli

        def stuck(args):
            staged = StagedOutput({str(tmp_path / "out")!r})
            staged.path.mkdir()
            ready = False
            while True:
                try:
                    if not ready:
                        ready = print("staged", flush=True) or True
                    time.sleep(0.05)
                except KeyboardInterrupt:   # a cleanup that never ends
                    print("first", flush=True)

        import ms_speed_planner.tools.cmd_plan as cmd_plan
        cmd_plan._cmd_plan = stuck
        sys.exit(cli.main(["plan", "--route", "x.csv"]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "staged"
        assert list(tmp_path.glob(".out.*.partial"))
        proc.send_signal(signal.SIGINT)
        assert proc.stdout.readline().strip() == "first"
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and time.monotonic() - sent < 2.0
    assert "SIGINT again: exiting at once" in stderr
    assert list(tmp_path.iterdir()) == []


# --- progress --------------------------------------------------------------------------------------------

class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_progress_lines_without_a_terminal(tmp_path):
    """Plain lines at the interval, no ETA until warmed up, none of the solver's set-up counted, no \\r."""
    clock, stream = _Clock(), io.StringIO()
    p = Progress("plan adaptive", 10.0, unit="km", mode="auto", stream=stream, interval_s=5.0, clock=clock)
    assert p.mode == "lines"
    clock.t += 300.0                 # building the solver: not work
    p.update(0.01)                   # first tick
    clock.t += 1.0
    p.update(0.05)
    assert stream.getvalue() == ""   # before the first interval
    clock.t += 5.0
    p.update(0.2)                    # 6 s after the first tick, 2 % done
    clock.t += 6.0
    p.update(0.5)
    clock.t += 30.0
    p.close(complete=True)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "plan adaptive: 0.2 of 10.0 km (2 %), 0:06 elapsed, ETA 5:09"   # 9.8 km at 0.19 km / 6 s
    assert lines[1] == "plan adaptive: 0.5 of 10.0 km (5 %), 0:12 elapsed, ETA 3:53"
    assert lines[2] == "plan adaptive: 10.0 of 10.0 km (100 %), 0:42 elapsed, ETA 0:00"
    assert "\r" not in stream.getvalue()
    # the ETA of the first line is the mean rate since the first tick (not 300 s of set-up / 0.1 %)
    q = Progress("x", 10.0, stream=io.StringIO(), mode="lines", clock=clock)
    q.update(0.01)
    clock.t += 1.0
    q.update(0.02)
    assert np.isnan(q.eta_s())       # 1 s and 0.2 %: too early to say


def test_progress_bar_on_a_terminal_and_quiet():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    with Progress("replay", 120.0, unit="s", decimals=0, stream=stream) as p:
        assert p.mode == "bar"
        p.update(10.0)
    text = stream.getvalue()
    assert "\r" in text and "replay: 100%" in text and "120/120 s" in text and "ETA 0:00" in text
    quiet = Tty()
    with Progress("replay", 120.0, mode="off", stream=quiet) as p:
        p.update(60.0)
        p.write("note")
    assert quiet.getvalue() == ""


def test_plan_progress_off_a_terminal_and_quiet(tmp_path):
    proc = run("plan", "--route", str(ROUTE), *SHORT, "--out", str(tmp_path / "a"), "--no-plot",
               "--progress-interval-s", "0.1")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines and all(line.startswith("plan adaptive: ") and " km (" in line for line in lines), proc.stderr
    assert lines[-1].startswith("plan adaptive: 0.10 of 0.10 km (100 %)")
    assert "\r" not in proc.stderr
    proc = run("plan", "--route", str(ROUTE), *SHORT, "--out", str(tmp_path / "b"), "--no-plot", "--quiet")
    assert proc.returncode == 0 and proc.stderr == ""


@pytest.mark.parametrize(("extra", "expected"), [
    (("--msi-target", "2", "--cost", "ms"), "drop --cost/--weight"),
    (("--msi-target", "0"), "--msi-target 0: must be > 0"),
    (("--msi-target", "90"), "--msi-target 90"),
    (("--msi-target", "nan"), "--msi-target nan"),
])
def test_bad_msi_targets_are_named(tmp_path, capsys, extra, expected):
    fails(capsys, ["plan", "--route", str(ROUTE), *SHORT, "--out", str(tmp_path / "o"), *extra], expected)
    assert list(tmp_path.iterdir()) == []


def test_plan_to_an_msi_target_writes_the_search(tmp_path, capsys):
    out = tmp_path / "budget"
    assert cli.main(["plan", "--route", str(ROUTE), *SHORT, "--msi-target", "5", "--out", str(out), "--no-plot",
                     "--quiet"]) == 0
    record = json.loads((out / "budget.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert record["target_pct"] == 5.0 and record["met"] is True
    assert record["msi_max_pct"] <= 5.0
    assert record["plans"] == len(record["trials"]) >= 1
    assert summary["travel_time_s"] == pytest.approx(min(t["travel_time_s"] for t in record["trials"]
                                                         if t["msi_max_pct"] <= 5.0), rel=1e-9)
    assert "comfort budget 5 %" in capsys.readouterr().out


def test_a_bag_directory_named_like_sqlite_is_still_mcap(tmp_path, capsys):
    from ms_speed_planner.io.bag import bag_info

    out = tmp_path / "drive.db3"
    assert cli.main(["make-bag", "--route", str(ROUTE), "--start-m", "7450", "--end-m", "7480", "--out",
                     str(out)]) == 0
    assert "(mcap," in capsys.readouterr().out and bag_info(out).storage == "mcap"


def test_the_entry_points_run_blas_on_one_thread_unless_the_user_chose():
    probe = textwrap.dedent("""
        import json, os, sys
        import numpy, scipy.linalg, threadpoolctl
        from ms_speed_planner.processes import single_threaded_blas
        before = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
        single_threaded_blas()
        after = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
        print(json.dumps({"before": before, "after": after, "env": os.environ.get("OPENBLAS_NUM_THREADS")}))
    """)
    clean = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    runs = {}
    for name, extra in (("default", {}), ("chosen", {"OPENBLAS_NUM_THREADS": "2"})):
        out = subprocess.run([sys.executable, "-c", probe], env={**clean, **extra}, capture_output=True, text=True,
                             timeout=60, check=True)
        runs[name] = json.loads(out.stdout)
    default, chosen = runs["default"], runs["chosen"]
    assert default["after"] and set(default["after"]) == {1} and default["env"] == "1"
    if (os.cpu_count() or 1) > 1:
        assert max(default["before"]) > 1   # the probe can fail: OpenBLAS starts with more threads
    assert chosen["env"] == "2" and chosen["after"] == chosen["before"]
