"""``run_sweep``: check every point, then run the points not done yet and write the sweep folder."""

from __future__ import annotations

import hashlib
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import scenario as scenario_mod
from ..errors import UserError
from ..metrics import DEFAULT_FALL_DEG, DEFAULT_TRANSIENT, REQUIRED
from ..progress import CountProgress
from .executors import main_thread, raise_interrupt, run_dask, run_local, start_pool
from .spec import Point, jsonable, make_points
from .storage import SweepTable, check_same_settings, columns, finished_records, read_sweep_csv, write_json
from .worker import file_sha256


@dataclass
class SweepResult:
    out_dir: Path
    points: list[Point]
    records: dict[str, dict]  # point id -> record
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    infra: int = 0  # points that could not run (a worker died, the cluster lost them): retried on rerun
    fell: int = 0
    figures: list[Path] = field(default_factory=list)
    csv_path: Path | None = None
    wall_time: float = 0.0


class SweepProgress(CountProgress):
    """``sweep paper   0.0%|..........| 0/30 points  0 failed  ETA    -`` at once (the workers take a
    while to start), then per finished item (:class:`cosim.progress.CountProgress`)."""

    def __init__(self, label: str, total: int, stream=None, unit: str = "points"):
        super().__init__(label, total, unit, stream)
        self(0, total)


def _check_settings(grid, random, duration, transient, fall_angle_deg) -> None:
    if not grid and not random:
        raise UserError("nothing to sweep: give --grid NAME=V1,V2,... and/or --random NAME=DIST")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration must be > 0, got {duration!r}")
    swept = {name for name, _values in grid} | {name for name, _dist in random}
    if duration is not None and "scenario.duration" in swept:
        raise UserError(f"--duration {duration:g} and a swept scenario.duration contradict each other: give one")
    if not (math.isfinite(transient) and transient >= 0):
        raise UserError(f"--transient must be >= 0, got {transient!r}")
    if not (0 < fall_angle_deg < 180):
        raise UserError(f"--fall-angle must be in (0, 180) deg, got {fall_angle_deg!r}")


def _check_points(scn0, scn_points: list, fmu_paths: dict) -> None:
    """The start values of the scenario and of every point, by the checks of ``cosim run``
    (cosim.runner.check_parameters, on the FMUs' model descriptions: nothing is loaded), before
    any point runs; a point may not change the FMU files."""
    from ..fmu_file import read_fmu_description
    from ..runner import check_parameters

    mds = {n: {v.name: v for v in read_fmu_description(p, n).modelVariables} for n, p in fmu_paths.items()}
    seen: set[str] = set()
    check_parameters(scn0, mds, seen)
    for p, s in scn_points:
        try:
            check_parameters(s, mds, seen)
        except UserError as e:
            raise UserError(f"point {p.index} ({', '.join(p.overrides())}): {e}") from None
        if any(s.instances[n].fmu != scn0.instances[n].fmu for n in s.instances):
            raise UserError(f"point {p.index}: the FMU of an instance cannot be swept")


def run_sweep(scenario: str, *, grid=(), random=(), samples: int | None = None, seed: int = 0,
              duration: float | None = None, out: str | Path = "sweep", workers: int | None = None,
              scheduler: str | None = None, overrides=(), fmu_dir: str | Path = "build", auto_build: bool = True,
              progress: bool = True, figures: bool = True, transient: float = DEFAULT_TRANSIENT,
              fall_angle_deg: float = DEFAULT_FALL_DEG, retry_failed: bool = False,
              controller: str = "native") -> SweepResult:
    """Run the sweep; ``grid``: [(name, values)], ``random``: [(name, Dist)] (see
    :func:`~cosim.sweep.parse_grid`, :func:`~cosim.sweep.parse_random`).  Returns a
    :class:`SweepResult`; writes ``out``."""
    t_start = time.perf_counter()
    grid, random = list(grid), list(random)
    _check_settings(grid, random, duration, transient, fall_angle_deg)
    points = make_points(grid, random, samples, seed)

    path = scenario_mod.resolve_path(scenario)
    raw = scenario_mod.read_raw(path)
    if duration is not None:
        step = scenario_mod.from_dict(raw, path, list(overrides)).step
        try:
            scenario_mod.steps_for(duration, step)
        except UserError as e:
            raise UserError(f"--duration {duration:g}: {e}") from None
    base = list(overrides) + ([f"scenario.duration={duration!r}"] if duration is not None else [])
    scn0 = scenario_mod.from_dict(raw, path, base)
    missing = [c for c in REQUIRED if c not in scn0.record]
    if missing:
        raise UserError(f"{path}: a sweep needs the columns {', '.join(REQUIRED)} in [record]; "
                        f"missing {', '.join(missing)}")
    scn_points = [(p, scenario_mod.from_dict(raw, path, base + p.overrides())) for p in points]
    # the local workers start (spawn, imports) while this process checks every point
    pool = start_pool(workers, len(points)) if not scheduler and points else None
    try:
        return _check_and_run(raw, path, base, scn0, points, scn_points, grid, random, samples, seed, out, workers,
                              scheduler, fmu_dir, auto_build, progress, figures, transient, fall_angle_deg,
                              retry_failed, controller, pool, t_start)
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)  # run_local shut it down, unless a check failed


def _check_and_run(raw, path, base, scn0, points, scn_points, grid, random, samples, seed, out, workers, scheduler,
                   fmu_dir, auto_build, progress, figures, transient, fall_angle_deg, retry_failed, controller, pool,
                   t_start) -> SweepResult:
    from ..runner import resolve_fmus

    fmu_paths = resolve_fmus(scn0, fmu_dir, auto_build, controller=controller)
    # a point that sets structural controller values (m, weights) runs its own native variant
    point_paths = {}
    by_values: dict[str, dict] = {}  # the FMU files, looked up once per distinct native controller's values
    from ..fmus import CONTROLLER_FMU

    for p, s in scn_points:
        values = repr(sorted((n, inst.fmu, sorted((k, repr(v.value)) for k, v in inst.parameters.items())
                              if inst.fmu == CONTROLLER_FMU else ()) for n, inst in s.instances.items()))
        if values not in by_values:
            by_values[values] = resolve_fmus(s, fmu_dir, auto_build, controller=controller)
        point_paths[p.id] = by_values[values]
    _check_points(scn0, scn_points, fmu_paths)

    out = Path(out)
    try:
        (out / "points").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {out / 'points'}: {e.strerror}") from None
    identity = {"scenario": str(path.resolve()), "scenario_sha": hashlib.sha256(path.read_bytes()).hexdigest(),
                "overrides": base, "transient": transient, "fall_angle_deg": fall_angle_deg}
    manifest_path = out / "sweep.json"
    check_same_settings(manifest_path, identity)
    files: dict[Path, dict] = {}  # FMU file -> its task entry, hashed once however many points use it

    def fmu_files(paths: dict) -> dict:
        for q in paths.values():
            if q not in files:
                files[q] = {"name": Path(q).name, "sha": file_sha256(q), "path": str(Path(q).resolve())}
        return {n: files[q] for n, q in paths.items()}

    fmus = fmu_files(fmu_paths)
    names = [n for n, _ in grid] + [n for n, _ in random]
    manifest = {"identity": identity, "scenario": scn0.name, "grid": [[n, v] for n, v in grid],
                "random": [[n, d.text] for n, d in random], "samples": samples, "seed": seed,
                "duration": scn0.duration, "points": len(points), "fmus": {n: f["sha"] for n, f in fmus.items()},
                "columns": columns(names, bool(random))}
    write_json(manifest_path, manifest)

    records = finished_records(out, points, retry_failed)  # resume: the points already done in this folder
    todo = [p for p in points if p.id not in records]
    result = SweepResult(out, points, records, skipped=len(records), csv_path=out / "sweep.csv")
    table = SweepTable(result.csv_path, points, names, bool(random))
    table.write_all(records)
    by_id = {p.id: p for p in points}
    tasks = [{"id": p.id, "key": p.key, "raw": raw, "source": str(path), "base": base, "overrides": p.overrides(),
              "fmus": fmu_files(point_paths[p.id]), "transient": float(transient),
              "fall_angle": math.radians(fall_angle_deg)} for p in todo]
    bar = SweepProgress(f"sweep {scn0.name}", len(todo)) if progress and todo else None
    if progress and records:
        print(f"cosim sweep: {len(records)} of {len(points)} points already done in {out}/; skipped",
              file=sys.stderr)

    def finished(rec: dict) -> None:
        p = by_id[rec["id"]]
        rec["params"] = {k: jsonable(v) for k, v in p.params.items()}
        rec["sample"] = p.sample
        rec["index"] = p.index
        if not rec.get("infra"):
            write_json(out / "points" / f"{p.id}.json", rec)
        records[p.id] = rec
        result.ran += 1
        table.append(p, rec)
        if bar is not None:
            bar.update(bool(rec.get("error")))

    interrupted = False
    old_term = signal.signal(signal.SIGTERM, raise_interrupt) if main_thread() else None  # like SIGINT
    try:
        if tasks:
            if scheduler:
                run_dask(scheduler, tasks, finished)
            else:
                run_local(tasks, workers, finished, pool=pool)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if bar is not None:
            bar.close()
        table.write_all(records)  # the final sweep.csv, in point order, replaces the appended one at once
    if interrupted:
        raise KeyboardInterrupt
    result.failed = sum(1 for r in records.values() if r.get("error"))
    result.infra = sum(1 for r in records.values() if r.get("infra"))
    result.fell = sum(1 for r in records.values() if not r.get("error") and (r.get("metrics") or {}).get("fell"))
    if figures:
        from .plots import write_sweep_figures

        result.figures = write_sweep_figures(read_sweep_csv(result.csv_path), names=[n for n, _ in grid],
                                             random=[n for n, _ in random], out_dir=out,
                                             title=f"{scn0.name}, {scn0.duration:g} s")
    result.wall_time = time.perf_counter() - t_start
    manifest.update({"ran": result.ran, "skipped": result.skipped, "failed": result.failed, "fell": result.fell,
                     "figures": [p.name for p in result.figures], "wall_time_s": result.wall_time})
    write_json(manifest_path, manifest)
    return result
