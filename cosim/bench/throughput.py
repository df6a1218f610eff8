"""The throughputs ``cosim bench`` adds to ``bench.json``: the studies' closed loop (native FMUs in the
C loop against the Python library's loop) and a sweep (its wall time against the stepping it does).

The machine's other load shows in both; the ratios are measured side by side in one process."""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path

STUDY_POINTS = (0.0, 4.0, 8.0, -6.0)  # alpha0 (deg) of the study's points, at rest: all caught and held
STUDY_DURATION = 5.0  # s, as the domain study's points
SWEEP_POINTS = 10


def study_throughput(fmu_dir) -> dict:
    """us per sample of the domain study's IHMPC points: on the native FMUs (:mod:`cosim.studies.loop`,
    instances kept across points) and in ``closed_loop.simulate`` (the Python reference, one point)."""
    from plant_fmu.parameters import PendulumParameters

    from ..closed_loop import simulate
    from ..studies.controllers import BLOCKS, PRESET
    from ..studies.loop import StudyLoop, fmu_paths

    paths = fmu_paths(fmu_dir, "ihmpc")
    loop = StudyLoop(paths["plant"], paths["controller"])
    try:
        loop.run(0.1, {"alpha0": 0.0}, {"start_mode": 1})  # instantiation, outside the clock
        samples, t0 = 0, time.perf_counter()
        for a0 in STUDY_POINTS:
            r = loop.run(STUDY_DURATION, {"alpha0": math.radians(a0)}, {"start_mode": 1}, stop_angle=math.radians(20))
            samples += len(r["time"])
        native = (time.perf_counter() - t0) / samples * 1e6
    finally:
        loop.release()
    params = PendulumParameters.preset(PRESET)
    block = BLOCKS["ihmpc"].make(params, 1.0, 12.0)
    t0 = time.perf_counter()
    r = simulate(params, STUDY_DURATION, controller=block, x0=(0.0, math.radians(STUDY_POINTS[1]), 0.0, 0.0),
                 stop_angle=math.radians(20))
    python = (time.perf_counter() - t0) / len(r["time"]) * 1e6
    return {"native_us_per_sample": native, "python_us_per_sample": python, "speedup": python / native,
            "points": len(STUDY_POINTS), "note": "the domain study's IHMPC points, 5 s each, one process"}


def sweep_throughput(scenario: str, fmu_dir, work_dir) -> dict:
    """A sweep of ``SWEEP_POINTS`` points of ``scenario`` (the noise seed swept) on 1 and on 2 local
    workers: its wall time over the stepping of its points (one run's C loop time, measured here,
    times the points), and the 2-worker speed-up."""
    from .. import scenario as scenario_mod
    from ..master import build_master
    from ..runner import resolve_fmus
    from ..sweep import parse_grid, run_sweep

    scn = scenario_mod.load(scenario, [])
    paths = resolve_fmus(scn, fmu_dir, auto_build=False)
    res = build_master(scn, paths).run(scn.duration)
    stepping = res.loop_time
    grid = [parse_grid(f"plant.noise_seed=1:{SWEEP_POINTS}:1")]
    walls = {}
    tmp = Path(tempfile.mkdtemp(prefix="cosim_bench_sweep_", dir=work_dir))
    try:
        for workers in (1, 2):
            t0 = time.perf_counter()
            run_sweep(scenario, grid=grid, workers=workers, out=tmp / str(workers), fmu_dir=fmu_dir, progress=False,
                      figures=False)
            walls[workers] = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"points": SWEEP_POINTS, "scenario": scn.name, "one_run_stepping_s": stepping,
            "wall_1_worker_s": walls[1], "wall_2_workers_s": walls[2],
            "wall_over_stepping_1_worker": walls[1] / (SWEEP_POINTS * stepping),
            "speedup_2_workers": walls[1] / walls[2],
            "note": "walls include the pool's start and every point's checks; a shared machine shows in the speed-up"}
