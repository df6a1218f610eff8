"""``run_domain``: the tasks of the domain study (:mod:`.domain`) not done yet, on a local pool or
a Dask cluster (the sweep's executors); each finished task is kept in ``OUT/domain_points/`` so that
a rerun with the same settings skips it; then the files of :mod:`.domain_report`."""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UserError
from . import domain_report
from .domain import DomainSettings, infra_record, make_tasks, run_task, task_record_problem, worker_init

LOOPS = ("native", "python")


def _fmu_files(fmu_dir, laws: list[str], auto_build: bool) -> dict[str, dict]:
    """law -> {"plant", "controller"}: the sweep's FMU entries (name, SHA-256, path) of the FMUs it runs
    on (:func:`.loop.fmu_paths`; a law without a native build has no controller entry)."""
    from ..sweep.worker import file_sha256
    from .loop import fmu_paths

    out, seen = {}, {}
    for law in laws:
        try:
            paths = fmu_paths(fmu_dir, law, auto_build)
        except ValueError as e:
            raise UserError(f"the native controller for {law}: {e}") from None
        entries = {}
        for inst, p in paths.items():
            if p is not None and p not in seen:
                seen[p] = {"name": Path(p).name, "sha": file_sha256(p), "path": str(Path(p).resolve())}
            if p is not None:
                entries[inst] = seen[p]
        out[law] = entries
    return out


@dataclass
class DomainResult:
    out_dir: Path
    settings: DomainSettings
    records: dict[str, dict]  # task id -> record
    areas: list[dict] = field(default_factory=list)
    ran: int = 0
    skipped: int = 0
    infra: int = 0
    files: list[Path] = field(default_factory=list)
    wall_time: float = 0.0


def run_domain(settings: DomainSettings | None = None, *, out: str | Path = "results/domain",
               workers: int | None = None, scheduler: str | None = None, progress: bool = True,
               figures: bool = True, loop: str = "native", fmu_dir: str | Path = "build",
               auto_build: bool = True) -> DomainResult:
    """Run the study (the tasks not done yet in ``out``) and write its files (:mod:`.domain_report`).
    ``loop``: ``"native"`` (the FMUs in ``fmu_dir``, built there when missing and ``auto_build``:
    :mod:`.loop`) or ``"python"`` (``closed_loop.simulate``, the reference)."""
    from ..sweep.executors import _fmu_blobs, run_dask, run_local
    from ..sweep.run import SweepProgress
    from ..sweep.storage import load_finished, write_json

    t_start = time.perf_counter()
    s = settings if settings is not None else DomainSettings()
    s.check()
    if workers is not None and scheduler:
        raise UserError("--workers and --scheduler exclude each other: give one")
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if loop not in LOOPS:
        raise UserError(f"--loop {loop}: choose {' or '.join(LOOPS)}")
    out = Path(out)
    folder = out / "domain_points"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {folder}: {e.strerror}") from None
    tasks = make_tasks(s)
    by_id = {t["id"]: t for t in tasks}
    records = load_finished(folder, {t["id"]: t["key"] for t in tasks}, label="cosim study domain", what="task",
                            check=functools.partial(task_record_problem, by_id))
    todo = [t for t in tasks if t["id"] not in records]
    if loop == "native" and todo:
        files = _fmu_files(fmu_dir, sorted({t["controller"] for t in todo}), auto_build)
        todo = [{**t, "fmus": files[t["controller"]]} for t in todo]
    result = DomainResult(out, s, records, skipped=len(records))
    if progress and records:
        print(f"cosim study domain: {len(records)} of {len(tasks)} tasks already done in {folder}/; skipped",
              file=sys.stderr)
    bar = SweepProgress("domain", sum(len(t["alpha0_deg"]) for t in todo)) if progress and todo else None

    def finished(rec: dict) -> None:
        if not rec.get("infra"):
            write_json(folder / f"{rec['id']}.json", rec)
        records[rec["id"]] = rec
        result.ran += 1
        if bar is not None:  # counted in points: a task is one alpha_dot0's row of them
            bar.update(bool(rec.get("infra")), n=len(by_id[rec["id"]]["alpha0_deg"]))

    try:
        if todo and scheduler:
            run_dask(scheduler, todo, finished, function=run_task, shared=_fmu_blobs if loop == "native" else None,
                     failed=infra_record)
        elif todo:
            run_local(todo, workers, finished, function=run_task, initializer=worker_init, failed=infra_record)
    finally:
        if bar is not None:
            bar.close()
    result.infra = sum(1 for r in records.values() if r.get("infra"))
    result.wall_time = time.perf_counter() - t_start
    result.areas, result.files = domain_report.write(out, s, tasks, records, figures=figures,
                                                     wall_time=result.wall_time)
    return result
