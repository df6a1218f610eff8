"""Resume of ``cosim sweep`` from a folder whose files were damaged (hand-edited, half-written, junk):
a point record that is not one is named in one line and its point is rerun, a folder in its place
or a ``sweep.json`` that cannot say the settings refuses the resume (exit 2, one line); the good
points are kept, never a traceback."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from cosim.cli import main
from cosim.metrics import METRICS
from cosim.sweep import read_sweep_csv
from cosim.sweep.storage import check_same_settings

GRID = "plant.alpha_dot0=0,0.05,0.1,0.15,0.2,0.25"  # start values: one FMU for every point


def _argv(fmu_dir, out):
    return ["sweep", "balance", "--grid", GRID, "--duration", "0.1", "--workers", "2", "--no-figures", "-q",
            "--fmu-dir", str(fmu_dir), "--out", str(out)]


@pytest.fixture(scope="module")
def finished_sweep(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "sweep"
    assert main(_argv(fmu_dir, out)) == 0
    return out


@pytest.fixture
def sweep(finished_sweep, tmp_path):
    """A copy of the finished sweep: {"out": folder, "files": the 6 point records in point order}."""
    out = tmp_path / "sweep"
    shutil.copytree(finished_sweep, out)
    ids = {json.loads(f.read_text())["index"]: f for f in (out / "points").glob("*.json")}
    return {"out": out, "files": [ids[k] for k in range(6)]}


def _metrics(out):
    return [[row[c] for c in METRICS] for row in read_sweep_csv(out / "sweep.csv")]


def test_a_damaged_point_record_is_named_and_its_point_rerun(fmu_dir, sweep, capsys):
    out, files = sweep["out"], sweep["files"]
    before = _metrics(out)
    good = files[5].read_bytes()
    files[0].write_text("[1, 2]\n")  # a list
    rec = json.loads(files[1].read_text())
    files[1].write_text(json.dumps({**rec, "metrics": "garbage"}))
    files[2].write_bytes(files[2].read_bytes()[:100])  # half-written
    files[3].write_bytes(bytes(range(128, 256)) * 2)  # binary junk
    rec = json.loads(files[4].read_text())
    rec["metrics"]["fell"] = "no"
    files[4].write_text(json.dumps(rec))
    rc = main(_argv(fmu_dir, out))
    err = capsys.readouterr().err
    assert rc == 0 and "Traceback" not in err, err
    notes = [line for line in err.splitlines() if line.startswith("cosim sweep: note:")]
    reasons = ["(a list, not an object)", "(its 'metrics' is a string, not an object)", "(not complete JSON (",
               "(not UTF-8 text)", "(its metric 'fell' is a string, not a finite number)"]
    assert len(notes) == 5, err
    for f, reason in zip(files, reasons, strict=False):
        [line] = [n for n in notes if str(f) in n]
        assert f"{f} is not a point's record {reason}" in line and line.endswith("; its point is rerun"), line
    assert "6 points: 5 run, 1 already done, 0 failed" in err
    assert files[5].read_bytes() == good  # the good point is kept, not rerun
    assert all(isinstance(json.loads(f.read_text())["metrics"], dict) for f in files)
    assert _metrics(out) == before  # the reruns give the same rows (each point is deterministic)


def test_a_metric_that_is_not_a_finite_number_is_damage_and_its_point_rerun(fmu_dir, sweep, capsys):
    """JSON's true, NaN and 1e999 (inf) parse as numbers in Python; a sweep never writes them (flags are
    0/1, json.dumps(allow_nan=False)): the record is named with the metric and its point rerun."""
    out, files = sweep["out"], sweep["files"]
    before = _metrics(out)
    for f, value in zip(files, ("true", "NaN", "1e999", "-Infinity"), strict=False):
        f.write_text(f.read_text().replace('"completed": 1', f'"completed": {value}', 1))
    rc = main(_argv(fmu_dir, out))
    err = capsys.readouterr().err
    assert rc == 0 and "Traceback" not in err, err
    notes = [line for line in err.splitlines() if line.startswith("cosim sweep: note:")]
    assert len(notes) == 4, err
    for f, shown in zip(files, ("true", "nan", "inf", "-inf"), strict=False):
        [line] = [n for n in notes if str(f) in n]
        assert f"(its metric 'completed' is {shown}, not a finite number); its point is rerun" in line, line
    assert "6 points: 4 run, 2 already done, 0 failed" in err
    assert all(json.loads(f.read_text())["metrics"]["completed"] == 1 for f in files)
    assert _metrics(out) == before


def test_a_folder_in_place_of_a_point_record_refuses_the_resume(fmu_dir, sweep, capsys):
    out, files = sweep["out"], sweep["files"]
    kept = {f: f.read_bytes() for f in files[1:]}
    files[0].unlink()
    files[0].mkdir()
    rc = main(_argv(fmu_dir, out))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == f"cosim sweep: error: {files[0]} is a folder, not a point's record: remove it " \
                              "(its point is then rerun)", err
    assert files[0].is_dir() and all(f.read_bytes() == b for f, b in kept.items())


@pytest.mark.parametrize("content, reason", [
    ('{"identity": 3}', "its 'identity' is a number, not an object"),
    ('{"identity": ["scenario"]}', "its 'identity' is a list, not an object"),
    ('{"points": 6}', "it has no 'identity'"),
    ("[]", "a list, not an object"),
    ('{"identity": {"scen', "not complete JSON ("),
    (b"\x80\xfe\x00junk", "not UTF-8 text"),
    (None, "a folder"),
])
def test_a_sweep_json_that_cannot_say_the_settings_refuses_the_resume(fmu_dir, sweep, capsys, content, reason):
    out = sweep["out"]
    kept = {f: f.read_bytes() for f in sweep["files"]}
    manifest = out / "sweep.json"
    if content is None:
        manifest.unlink()
        manifest.mkdir()
    elif isinstance(content, bytes):
        manifest.write_bytes(content)
    else:
        manifest.write_text(content)
    rc = main(_argv(fmu_dir, out))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"cosim sweep: error: {manifest} is not a sweep's settings file ({reason}")
    assert f"the settings of the points recorded in {out / 'points'}/ are unknown" in err
    assert all(f.read_bytes() == b for f, b in kept.items())


def test_a_damaged_sweep_json_beside_no_point_is_rewritten(tmp_path, capsys):
    (tmp_path / "points").mkdir()
    (tmp_path / "sweep.json").write_text('{"identity": "x"}')
    check_same_settings(tmp_path / "sweep.json", {"scenario": "balance"})
    err = capsys.readouterr().err.strip()
    assert err == (f"cosim sweep: note: {tmp_path / 'sweep.json'} is not a sweep's settings file (its 'identity' "
                   "is a string, not an object) and no point is recorded beside it; it is rewritten")


def test_a_fifo_in_place_of_a_point_record_is_not_read(tmp_path, capsys):
    from cosim.sweep.storage import load_finished

    os.mkfifo(tmp_path / "a.json")  # reading it would block
    assert load_finished(tmp_path, {"a": "k"}) == {}
    err = capsys.readouterr().err.strip()
    assert err == f"cosim sweep: note: {tmp_path / 'a.json'} is not a point's record (not a regular file); " \
                  "its point is rerun"


def test_a_file_in_place_of_the_points_folder_refuses_the_sweep(fmu_dir, tmp_path, capsys):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "points").write_text("not a folder")
    rc = main(_argv(fmu_dir, out))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == f"cosim sweep: error: cannot create the output folder {out / 'points'}: File exists", err
