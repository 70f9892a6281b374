"""`ms-speed-planner evaluate`: the file contract, the summary line, and bad inputs."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner.tools.cli import main
from ms_speed_planner.core.evaluation import evaluate_profile

pytestmark = pytest.mark.unit

EXE = Path(sys.executable).parent / "ms-speed-planner"
SUMMARY = re.compile(r"^duration (\d+\.\d) s, max MSI (\d+\.\d\d) %, max ISO MSI (\d+\.\d\d) %$")
HEADER = ["t_s", "speed_mps", "a_t_mps2", "note", "a_n_mps2"]


def _write_profile(path: Path, *, duration_s=600.0, dt_s=0.1, seed=0) -> dict[str, np.ndarray]:
    """Write 10 min of smooth random accelerations, with two extra columns, to ``path``."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)
    smooth = np.ones(30) / 30
    a_t = 1.2 * np.convolve(rng.normal(0.0, 1.0, t.size), smooth, "same")
    a_n = 2.0 * np.convolve(rng.normal(0.0, 1.0, t.size), smooth, "same")
    speed = 20.0 + np.cumsum(a_t) * dt_s
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(HEADER)
        for k in range(t.size):
            w.writerow([repr(t[k].item()), "%.3f" % speed[k], repr(a_t[k].item()),
                        f"seg {k // 100}, part", repr(a_n[k].item())])
    return {"t_s": t, "a_t_mps2": a_t, "a_n_mps2": a_n}


def _read(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _check_output(inp: Path, out: Path, data: dict[str, np.ndarray], stdout: str, iso_filter="exact"):
    header_in, rows_in = _read(inp)
    header, rows = _read(out)
    assert header == header_in + ["h", "msi_pct", "msi_iso_pct"]
    assert len(rows) == len(rows_in) == data["t_s"].size
    assert [r[:len(header_in)] for r in rows] == rows_in   # original cells kept verbatim
    values = np.array([[float(c) for c in r[-3:]] for r in rows])
    ev = evaluate_profile(data["t_s"], data["a_t_mps2"], data["a_n_mps2"], iso_filter=iso_filter)
    # repr round-trips: the file holds exactly the evaluation
    np.testing.assert_array_equal(values, np.column_stack([ev.h, ev.msi_pct, ev.msi_iso_pct]))
    lines = stdout.strip().splitlines()
    assert len(lines) == 1
    m = SUMMARY.match(lines[0])
    assert m, lines[0]
    assert float(m.group(1)) == pytest.approx(ev.duration_s, abs=0.05)
    assert float(m.group(2)) == pytest.approx(ev.msi_max_pct, abs=0.005)
    assert float(m.group(3)) == pytest.approx(ev.msi_iso_max_pct, abs=0.005)
    assert ev.msi_max_pct > 0.1 and ev.msi_iso_max_pct > 0.1   # the profile is not trivial
    return values


def test_evaluate_in_process(tmp_path, capsys):
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    data = _write_profile(inp)
    assert main(["evaluate", "--profile", str(inp), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    exact = _check_output(inp, out, data, captured.out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.csv", "out.csv"]   # no temp file left

    out2 = tmp_path / "out_zn.csv"
    assert main(["evaluate", "--profile", str(inp), "--out", str(out2), "--iso-filter", "zuo_nayfeh_5"]) == 0
    fit = _check_output(inp, out2, data, capsys.readouterr().out, iso_filter="zuo_nayfeh_5")
    np.testing.assert_array_equal(fit[:, :2], exact[:, :2])   # the filter changes only the ISO column
    assert not np.array_equal(fit[:, 2], exact[:, 2])


def test_evaluate_replaces_an_existing_output_with_force(tmp_path, capsys):
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    data = _write_profile(inp, duration_s=120.0)
    out.write_text("old\n")
    assert main(["evaluate", "--profile", str(inp), "--out", str(out)]) == 2   # one policy: --force to replace
    assert f"{out}: already exists" in capsys.readouterr().err and out.read_text() == "old\n"
    assert main(["evaluate", "--profile", str(inp), "--out", str(out), "--force"]) == 0
    _check_output(inp, out, data, capsys.readouterr().out)


def test_evaluate_as_a_subprocess(tmp_path):
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    data = _write_profile(inp)
    proc = subprocess.run([str(EXE), "evaluate", "--profile", str(inp), "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    _check_output(inp, out, data, proc.stdout)


_GOOD = "t_s,a_t_mps2,a_n_mps2,x\n0.0,0.0,0.0,a\n0.1,0.1,0.2,b\n0.2,0.0,0.1,c\n"


@pytest.mark.parametrize(("content", "expected"), [
    (None, r"no such file"),
    ("", r"empty file"),
    ("\n\n", r"empty file"),
    ("t_s,a_t_mps2,a_n_mps2\n", r"a profile needs at least 2 samples, got 0"),
    ("t_s,a_t_mps2,a_n_mps2\n0.0,0.0,0.0\n", r"a profile needs at least 2 samples, got 1"),
    (_GOOD.replace("a_n_mps2", "a_lat"), r"missing column\(s\) a_n_mps2"),
    (_GOOD.replace("0.1,0.2,b", "0.1,fast,b"), r"a_n_mps2 in row 2 is not a number: 'fast'"),
    (_GOOD.replace("0.1,0.2,b", "0.1,,b"), r"a_n_mps2 in row 2 is not a number: ''"),
    (_GOOD.replace("0.1,0.2,b", "0.1,nan,b"), r"a_n_mps2 in row 2 is not finite \(nan\)"),
    (_GOOD.replace("0.2,0.0,0.1,c", "0.1,0.0,0.1,c"), r"t_s is not strictly increasing at row 3"),
    (_GOOD.replace("0.2,0.0,0.1,c", "0.05,0.0,0.1,c"), r"t_s is not strictly increasing at row 3"),
    (_GOOD.replace("0.1,0.1,0.2,b", "0.1,0.1,0.2"), r"row 2 has 3 cell\(s\), the header has 4"),
    (_GOOD.replace(",x\n", ",t_s\n"), r"column\(s\) t_s appear more than once"),
])
def test_bad_input_fails_cleanly_in_process(tmp_path, capsys, content, expected):
    inp, out = tmp_path / "bad profile.csv", tmp_path / "out.csv"
    if content is not None:
        inp.write_text(content)
    assert main(["evaluate", "--profile", str(inp), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"ms-speed-planner: error: {inp}: ")
    assert re.search(expected, captured.err), captured.err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if content is None else [inp.name])


def test_bad_input_leaves_an_existing_output_untouched(tmp_path, capsys):
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    inp.write_text(_GOOD.replace("0.2,0.0,0.1,c", "0.1,0.0,0.1,c"))
    out.write_text("previous result\n")
    assert main(["evaluate", "--profile", str(inp), "--out", str(out), "--force"]) == 2
    assert out.read_text() == "previous result\n"


def test_failure_while_writing_leaves_no_partial_file(tmp_path, capsys, monkeypatch):
    import ms_speed_planner.tools.cmd_evaluate as cli

    real_writer = csv.writer

    class FailingWriter:
        """A csv writer that fails after 100 rows, as a full disk would."""

        def __init__(self, fh, **kwargs):
            self._w = real_writer(fh, **kwargs)

        def writerow(self, row):
            self._w.writerow(row)

        def writerows(self, rows):
            for k, row in enumerate(rows):
                if k == 100:
                    raise OSError(28, "No space left on device")
                self._w.writerow(row)

    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    _write_profile(inp, duration_s=60.0)
    out.write_text("previous result\n")
    monkeypatch.setattr(cli.csv, "writer", FailingWriter)
    assert main(["evaluate", "--profile", str(inp), "--out", str(out), "--force"]) == 2
    assert f"disk full writing {out}" in capsys.readouterr().err
    assert out.read_text() == "previous result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.csv", "out.csv"]


def test_unwritable_output_is_an_error_naming_it(tmp_path, capsys):
    inp = tmp_path / "drive.csv"
    inp.write_text(_GOOD)
    out = tmp_path / "no_such_dir" / "out.csv"
    assert main(["evaluate", "--profile", str(inp), "--out", str(out)]) == 2
    assert f"ms-speed-planner: error: {out}: cannot write" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.csv"]


def test_bad_input_as_a_subprocess(tmp_path):
    inp, out = tmp_path / "drive.csv", tmp_path / "out.csv"
    inp.write_text(_GOOD.replace("0.1,0.2,b", "0.1,nan,b"))
    proc = subprocess.run([str(EXE), "evaluate", "--profile", str(inp), "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith(f"ms-speed-planner: error: {inp}: ")
    assert not out.exists()


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--input", "x.csv"])
    assert exc.value.code == 2
    assert "--output" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--input", "x.csv", "--output", "y.csv", "--iso-filter", "wk"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2
