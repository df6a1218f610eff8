"""A full disk while writing the results: one line, exit 1, result.csv keeps every whole row that
reached the disk (readable), summary.json written (saying so) when it fits, rows cut to make room
for it.  The full disk is a real small tmpfs (needs root, as CI has); the cut-back logic is also
checked with a writer that fails."""

from __future__ import annotations

import errno
import json
import os
import subprocess

import numpy as np
import pytest
from support import mock_scenario

import cosim.results as results
from cosim.cli import main
from cosim.master import Result
from cosim.results import ResultWriteError, read_csv, write_csv


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_disk_full_keeps_whole_rows_and_a_summary(fmus, small_disk, tmp_path, capsys):
    scn = mock_scenario(tmp_path, fmus, duration=20.0)  # 10000 rows, about 1.5 MB of CSV
    out = small_disk / "out"
    rc = main(["run", str(scn), "--out", str(out), "--no-figures"])
    written, err = capsys.readouterr()
    assert rc == 1, err
    errors = [line for line in err.splitlines() if line.startswith("cosim run: error")]
    assert len(errors) == 1 and errors[0] == err.strip().splitlines()[-1] and "Traceback" not in err, err
    assert "No space left on device" in errors[0] and "result.csv" in errors[0]
    assert "summary.json written" in errors[0]
    assert written == f"wrote {out}/summary.json\n"  # not result.csv: it holds only part of the rows
    assert not (out / "result.csv.part").exists()
    cols = read_csv(out / "result.csv")
    kept = len(cols["time"])
    assert 0 < kept < 10000
    assert f"it holds {kept} of 10000 rows" in errors[0]
    np.testing.assert_allclose(cols["time"], np.arange(kept) * 0.002, rtol=0, atol=1e-12)
    assert all(np.all(np.isfinite(v)) for v in cols.values())
    summary_text = (out / "summary.json").read_text()
    summary = json.loads(summary_text)
    assert summary["rows"] == 10000 and summary["completed"] is True
    assert f"it holds {kept} of 10000 rows" in summary["write_error"]
    # every whole row that fits beside the summary is kept: the room left is at most what the
    # summary was given (its size + 8 kB) and a few tmpfs pages
    st = os.statvfs(small_disk)
    assert st.f_bavail * st.f_frsize <= len(summary_text) + 8192 + 3 * 4096


def _result(n: int) -> Result:
    t = np.arange(n) * 0.002
    return Result(columns=["theta", "mode"], refs=["plant.theta", "controller.mode"], time=t,
                  data=np.column_stack([np.sin(t), np.ones(n)]), n_rows=n)


def test_a_failing_write_cuts_the_file_back_to_whole_rows(tmp_path, monkeypatch):
    budget = [30000]  # bytes the "disk" takes; the write that crosses it is partial, then ENOSPC
    real_write = os.write

    def write(fd, data):
        if budget[0] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data[:budget[0]]))
        budget[0] -= n
        return n

    monkeypatch.setattr(results.os, "write", write)
    monkeypatch.setattr(results, "CSV_CHUNK_ROWS", 100)
    with pytest.raises(ResultWriteError) as e:
        write_csv(_result(5000), tmp_path / "result.csv")
    kept = e.value.rows_kept
    assert 0 < kept < 5000 and kept % 100 != 0 and f"it holds {kept} of 5000 rows" in str(e.value)
    text = (tmp_path / "result.csv").read_bytes()
    lines = text.splitlines(keepends=True)
    assert len(lines) == kept + 1 and text.endswith(b"\n")
    monkeypatch.undo()
    write_csv(_result(5000), tmp_path / "full.csv")  # the whole file: the next row would not have fitted
    full = (tmp_path / "full.csv").read_bytes().splitlines(keepends=True)
    assert lines == full[:kept + 1] and len(text) <= 30000 < len(text) + len(full[kept + 1])
    cols = read_csv(tmp_path / "result.csv")
    assert len(cols["time"]) == kept and np.all(cols["mode"] == 1)
    assert not (tmp_path / "result.csv.part").exists()



def _fill(mnt, leave: int) -> None:
    """Fill the tmpfs at ``mnt`` but ``leave`` bytes (a filler file)."""
    fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError:
        pass
    os.ftruncate(fd, max(0, os.fstat(fd).st_size - leave))
    os.close(fd)


def test_with_4_kb_free_the_rows_stay_when_the_summary_cannot_be_written(fmus, small_disk, tmp_path, capsys):
    """One tmpfs page free: result.csv takes it (about 30 rows); cutting every row frees nothing (the header's
    page stays), so the summary cannot be written: the rows are put back, and the one error line names both
    files and their cause; no summary.json, no 'wrote' line, exit 1."""
    scn = mock_scenario(tmp_path, fmus, duration=20.0)
    out = small_disk / "out"
    out.mkdir()
    _fill(small_disk, 4096)
    rc = main(["run", str(scn), "--out", str(out), "--no-figures"])
    written, err = capsys.readouterr()
    assert rc == 1 and written == "" and "Traceback" not in err, err
    [error] = [line for line in err.splitlines() if line.startswith("cosim run: error")]
    cols = read_csv(out / "result.csv")
    kept = len(cols["time"])
    assert kept > 10, kept  # the rows that reached the disk, not cut for a summary that did not fit
    np.testing.assert_allclose(cols["time"], np.arange(kept) * 0.002, rtol=0, atol=1e-12)
    assert error == (f"cosim run: error: cannot write {out}/result.csv: No space left on device; it holds {kept} of "
                     f"10000 rows, ending on a whole line; cannot write {out}/summary.json: No space left on device; "
                     "no summary.json")
    assert sorted(p.name for p in out.iterdir()) == ["result.csv"]


def test_rows_cut_for_a_summary_are_put_back_whole(tmp_path, monkeypatch):
    write_csv(_result(2000), tmp_path / "full.csv")
    full = (tmp_path / "full.csv").read_bytes()
    (tmp_path / "result.csv").write_bytes(full)
    err = ResultWriteError(tmp_path / "result.csv", 2000, 5000, OSError(errno.ENOSPC, "No space left on device"))
    cut = err.drop_rows(10000, "summary.json")
    assert cut.rows_kept < 2000 and "rows dropped to make room for summary.json" in str(cut)
    assert cut.undo_drop() is err and (tmp_path / "result.csv").read_bytes() == full
    cut = err.drop_rows(10000, "summary.json")
    size = (tmp_path / "result.csv").stat().st_size
    monkeypatch.setattr(results.os, "write", lambda fd, data: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full")))
    assert cut.undo_drop() is cut and (tmp_path / "result.csv").stat().st_size == size  # still whole rows


def test_a_sweep_onto_a_nearly_full_disk_names_the_file_and_leaves_no_part_file(fmu_dir, small_disk, capsys):
    """8 kB free: the sweep stops with one error line naming the file it could not write (no traceback, exit
    1), leaves no half-written .part file, and, once there is room, the same command completes the sweep."""
    out = small_disk / "sweep"
    out.mkdir()
    _fill(small_disk, 8192)
    argv = ["sweep", "balance", "--grid", "plant.alpha_dot0=0,0.05,0.1", "--duration", "0.05", "--workers", "1",
            "--no-figures", "-q", "--fmu-dir", str(fmu_dir), "--out", str(out)]
    rc = main(argv)
    err = capsys.readouterr().err
    [error] = [line for line in err.splitlines() if line.startswith("cosim sweep: error")]
    assert rc == 1 and "Traceback" not in err, err
    assert error.startswith(f"cosim sweep: error: cannot write {out}/") and "No space left on device" in error, error
    assert not [p for p in out.rglob("*.part")], sorted(out.rglob("*"))
    (small_disk / "filler").unlink()
    assert main(argv) == 0
    assert len(list((out / "points").glob("*.json"))) == 3
