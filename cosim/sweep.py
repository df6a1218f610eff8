"""``cosim sweep``: many full co-simulations of one scenario (grid x Monte Carlo), locally or on Dask.

Each *point* is one complete co-simulation of the scenario with ``--set``-style overrides (names
exactly as ``--set`` takes them: ``controller.m``, ``plant.Beq_scale``, ``scenario.duration``,
``signal.theta_ref.amplitude`` ...).  Points are the cartesian product of the ``--grid``
parameters (the first ``--grid`` varies slowest) and, for each grid point, ``--samples`` random
draws of the ``--random`` parameters.

``--grid NAME=V1,V2,...``      values are TOML literals like ``--set`` (``3``, ``1.5e-3``, ``paper``);
                               ``NAME=A:B:S`` is the range A, A+S, ... up to B inclusive
``--random NAME=DIST``         ``uniform(a,b)``, ``normal(mu,sigma)``, ``lognormal(mu,sigma)`` (of log),
                               ``loguniform(a,b)``, ``randint(a,b)`` (integers, both ends included),
                               ``choice(v1,v2,...)``
``--samples N``                draws per grid point (needs a ``--random``)
``--seed N``                   draw k of parameter NAME comes from ``numpy.random.default_rng([seed, k,
                               crc32(NAME)])``: reproducible, independent of the process that runs it,
                               of the order of the ``--random`` options, and the same at every grid
                               point (common random numbers, so grid values are compared on the same
                               mismatch draws)

Execution: a local pool of ``--workers`` processes (``spawn``; each loads the FMUs itself), or a
Dask distributed cluster (``--scheduler tcp://HOST:PORT``), to which the FMU files are sent
(scattered once to every worker, written there to a temporary folder keyed by their SHA-256):
no shared file system is needed, only this package installed on the workers.  The FMUs are
built (in a subprocess) once, up front, in the calling process.

Output folder: ``sweep.csv`` (one row per point: ``point``, the swept parameters named as given,
``sample``, the metrics of :mod:`cosim.sweep_metrics`, ``error``), ``points/*.json`` (one per
finished point; a rerun with the same folder skips them), ``sweep.json`` (the settings) and the
figures (``figure7.png``: oscillation and energy against the control horizon or the first
numeric grid parameter, like the chapter's Figure 7; ``robustness.png``: metrics against the
random parameters, histogram and fell fraction).  A point whose run fails is recorded with its
error; the sweep goes on.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import re
import signal
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import scenario as scenario_mod
from .errors import UserError
from .progress import ProgressBar
from .sweep_metrics import INTEGER_METRICS, METRICS, REQUIRED, TIMING, point_metrics

__all__ = ["Dist", "Point", "SweepResult", "make_points", "parse_grid", "parse_random", "read_sweep_csv",
           "register", "run_point", "run_sweep"]

MAX_POINTS = 100_000  # points of one sweep (each a full co-simulation): checked before any is generated
DEFAULT_TRANSIENT = 1.5  # s excluded from the steady state after each set-point change
DEFAULT_FALL_DEG = 45.0


# ---------------------------------------------------------------- syntax
def _name(text: str, opt: str) -> tuple[str, str]:
    if "=" not in text:
        raise UserError(f"{opt} {text}: expected NAME=... (e.g. {opt} controller.m=3,5,7)")
    name, rest = text.split("=", 1)
    name = name.strip()
    if not re.fullmatch(r"[A-Za-z_][\w\-]*(\.[\w\-\[\]]+)+", name):
        raise UserError(f"{opt} {text}: {name!r} is not a --set name like controller.m or plant.Beq_scale")
    if not rest.strip():
        raise UserError(f"{opt} {text}: no values after '='")
    return name, rest.strip()


def _number(text: str, where: str) -> float | int:
    v = scenario_mod.parse_value(text)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise UserError(f"{where}: {text.strip()!r} is not a finite number")
    return v


def parse_grid(text: str) -> tuple[str, list]:
    """``NAME=V1,V2,...`` or ``NAME=A:B:S`` -> (name, values)."""
    name, rest = _name(text, "--grid")
    where = f"--grid {text}"
    if ":" in rest and "," not in rest and not rest.startswith(('"', "'")):
        parts = rest.split(":")
        if len(parts) not in (2, 3):
            raise UserError(f"{where}: a range is A:B or A:B:STEP")
        a, b = _number(parts[0], where), _number(parts[1], where)
        s = _number(parts[2], where) if len(parts) == 3 else 1
        if not s > 0 or b < a:
            raise UserError(f"{where}: a range A:B:STEP needs A <= B and STEP > 0")
        n = int(math.floor((b - a) / s + 1e-9)) + 1
        if n > 100000:
            raise UserError(f"{where}: {n} values is too many")
        ints = all(isinstance(x, int) for x in (a, b, s))
        values = [a + i * s if ints else float(a + i * s) for i in range(n)]
    else:
        items = [x.strip() for x in rest.split(",")]
        if any(not x for x in items):
            raise UserError(f"{where}: empty value in the list (values are separated by single commas)")
        values = [scenario_mod.parse_value(x) for x in items]
    if len(set(map(repr, values))) != len(values):
        raise UserError(f"{where}: a value is listed twice")
    return name, values


_DISTS = {"uniform": 2, "normal": 2, "lognormal": 2, "loguniform": 2, "randint": 2, "choice": None}


@dataclass(frozen=True)
class Dist:
    """A distribution of ``--random`` (``text`` as given)."""

    kind: str
    args: tuple
    text: str

    def draw(self, rng: np.random.Generator):
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "lognormal":
            return float(rng.lognormal(a[0], a[1]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.kind == "randint":
            return int(rng.integers(a[0], a[1], endpoint=True))
        return a[int(rng.integers(len(a)))]  # choice


def parse_random(text: str) -> tuple[str, Dist]:
    """``NAME=DIST`` -> (name, Dist); see the module doc for the distributions."""
    name, rest = _name(text, "--random")
    where = f"--random {text}"
    m = re.fullmatch(r"([a-z]+)\s*\((.*)\)", rest)
    if not m:
        raise UserError(f"{where}: expected DIST(ARGS), one of uniform(a,b), normal(mu,sigma), lognormal(mu,sigma), "
                        "loguniform(a,b), randint(a,b), choice(v1,v2,...)")
    kind, body = m.group(1), m.group(2)
    if kind not in _DISTS:
        from .errors import did_you_mean

        raise UserError(f"{where}: unknown distribution {kind!r}{did_you_mean(kind, _DISTS)}; "
                        f"choose {', '.join(_DISTS)}")
    items = [x.strip() for x in body.split(",")] if body.strip() else []
    if kind == "choice":
        if not items or any(not x for x in items):
            raise UserError(f"{where}: choice needs one or more values")
        return name, Dist(kind, tuple(scenario_mod.parse_value(x) for x in items), rest)
    if len(items) != _DISTS[kind]:
        raise UserError(f"{where}: {kind} takes {_DISTS[kind]} numbers, got {len(items)}")
    a, b = (_number(x, where) for x in items)
    if kind in ("uniform", "loguniform", "randint") and not a < b and not (kind == "randint" and a == b):
        raise UserError(f"{where}: {kind}(a,b) needs a < b")
    if kind == "loguniform" and not a > 0:
        raise UserError(f"{where}: loguniform(a,b) needs a > 0")
    if kind in ("normal", "lognormal") and not b >= 0:
        raise UserError(f"{where}: {kind}(mu,sigma) needs sigma >= 0")
    if kind == "randint":
        if not (isinstance(a, int) and isinstance(b, int)):
            raise UserError(f"{where}: randint(a,b) takes whole numbers")
        return name, Dist(kind, (a, b), rest)
    return name, Dist(kind, (float(a), float(b)), rest)


# ---------------------------------------------------------------- points
@dataclass
class Point:
    """One co-simulation of the sweep: parameter values (grid, then random) and the sample."""

    index: int
    params: dict
    sample: int | None = None

    @property
    def key(self) -> str:
        """Canonical text of the parameter values (and sample): the resume key."""
        return json.dumps({"params": sorted([k, _jsonable(v)] for k, v in self.params.items()),
                           "sample": self.sample}, sort_keys=True)

    @property
    def id(self) -> str:
        return hashlib.sha1(self.key.encode()).hexdigest()[:16]

    def overrides(self) -> list[str]:
        return [f"{k}={scenario_mod._toml_value(v)}" for k, v in self.params.items()]


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def draw(dist: Dist, name: str, seed: int, sample: int):
    rng = np.random.default_rng([int(seed), int(sample), zlib.crc32(name.encode())])
    return dist.draw(rng)


def make_points(grid: list[tuple[str, list]], random: list[tuple[str, Dist]], samples: int | None = None,
                seed: int = 0) -> list[Point]:
    names = [n for n, _ in grid] + [n for n, _ in random]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise UserError(f"parameter {sorted(dup)[0]!r} is swept twice")
    if samples is not None and samples < 1:
        raise UserError(f"--samples must be >= 1, got {samples}")
    if samples is not None and not random:
        raise UserError("--samples N needs at least one --random parameter (grid points are deterministic)")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UserError(f"--seed must be a whole number >= 0, got {seed!r}")
    n_s = (samples or 1) if random else None
    count = math.prod(len(vals) for _, vals in grid) * (n_s or 1)
    if count > MAX_POINTS:
        sizes = " x ".join([str(len(v)) for _, v in grid] + ([f"{n_s} samples"] if n_s else []))
        raise UserError(f"the sweep has {sizes} = {count} points; at most {MAX_POINTS} are allowed")
    points: list[Point] = []
    combos = itertools.product(*[vals for _, vals in grid]) if grid else [()]
    for combo in combos:
        base = dict(zip([n for n, _ in grid], combo, strict=True))
        for k in range(n_s) if n_s is not None else [None]:
            params = dict(base)
            for name, dist in random:
                params[name] = draw(dist, name, seed, k)
            points.append(Point(len(points), params, k))
    return points


# ---------------------------------------------------------------- the work of one point (in a worker)
_FMU_CACHE = Path(tempfile.gettempdir()) / f"cosim-sweep-fmus-{os.getuid() if hasattr(os, 'getuid') else 0}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _materialize(fmus: dict, blobs: dict | None) -> dict[str, Path]:
    """instance -> FMU path on this machine: the parent's path (local pool), or the shipped bytes
    written once to a folder keyed by their hash (Dask)."""
    out = {}
    for inst, f in fmus.items():
        if blobs is None:
            out[inst] = Path(f["path"])
            continue
        d = _FMU_CACHE / f["sha"]
        p = d / f["name"]
        if not (p.is_file() and p.stat().st_size == len(blobs[f["sha"]])):
            d.mkdir(parents=True, exist_ok=True)
            part = d / f"{f['name']}.{os.getpid()}.part"
            part.write_bytes(blobs[f["sha"]])
            os.replace(part, p)
        out[inst] = p
    return out


def _one_line(e: BaseException) -> str:
    from .errors import SimulationError

    text = " ".join(str(e).split())
    return text if isinstance(e, UserError | SimulationError) and text else f"{type(e).__name__}: {text}"


def _empty_cols() -> dict:
    return {c: np.zeros(0) for c in ("time", *REQUIRED)}


def run_point(task: dict, blobs: dict | None = None) -> dict:
    """Run one point (in a worker process): returns {"id", "key", "metrics", "error", "infra"}.
    Never raises for a failing simulation: the error is in the result."""
    from .master import build_master

    t0 = time.perf_counter()
    error, infra = None, False
    metrics = None
    try:
        paths = _materialize(task["fmus"], blobs)
        scn = scenario_mod.from_dict(task["raw"], Path(task["source"]), task["base"] + task["overrides"])
        # record only what the metrics use: each recorded controller output is read from Python every step
        scn.record = {c: r for c, r in scn.record.items() if c in (*REQUIRED, "qp_status")}
        master = build_master(scn, paths)
        res = master.run(scn.duration, stop=lambda: bool(_WORKER_STOP))
        if res.interrupted:
            error, infra = "interrupted", True
        elif res.error is not None:
            error = _one_line(res.error)
        cols = {c: res[c] for c in ("time", *REQUIRED)}
        if "qp_status" in res:
            cols["qp_status"] = res["qp_status"]
        metrics = point_metrics(cols, res.step, scn, error=error, transient=task["transient"],
                                fall_angle=task["fall_angle"])
    except KeyboardInterrupt:
        error, infra = "interrupted", True
    except Exception as e:  # noqa: BLE001 - a failing point is recorded, not fatal
        error = _one_line(e)
    if metrics is None:
        metrics = point_metrics(_empty_cols(), 0.002, None, error=error or "no result") if error else {}
    wall = time.perf_counter() - t0
    metrics["wall_time"] = wall
    metrics["rtf"] = (metrics.get("sim_time") or 0.0) / wall if wall > 0 else None
    import socket

    return {"id": task["id"], "key": task["key"], "metrics": metrics, "error": error, "infra": infra,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


# ---------------------------------------------------------------- progress
class SweepProgress(ProgressBar):
    """``[####......]  40.0%  12/30 points  2 failed  ETA 35 s`` (cosim.progress.ProgressBar)."""

    def __init__(self, label: str, total: int, stream=None):
        super().__init__(label, 1.0, stream)
        self.total, self.done, self.failed = total, 0, 0

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        self(self.done, self.total)

    def __call__(self, k: int, n: int) -> None:
        frac = k / n if n else 1.0
        elapsed = time.perf_counter() - self._t0
        eta = elapsed / k * (n - k) if k else float("nan")
        self.show(frac, f"{k}/{n} points  {self.failed} failed  ETA {eta:5.0f} s")


# ---------------------------------------------------------------- files
def columns(param_names: list[str], has_sample: bool) -> list[str]:
    return ["point", *param_names, *(["sample"] if has_sample else []), *METRICS, *TIMING, "error"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _row(point: Point, rec: dict, names: list[str], has_sample: bool) -> list[str]:
    m = rec.get("metrics", {})
    cells = [str(point.index), *[_cell(point.params[n]) for n in names]]
    if has_sample:
        cells.append(_cell(point.sample))
    cells += [_cell(m.get(c)) for c in (*METRICS, *TIMING)]
    cells.append(rec.get("error") or "")
    return cells


def _write_json(path: Path, data) -> None:
    part = path.with_name(path.name + f".{os.getpid()}.part")
    part.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    os.replace(part, path)


def read_sweep_csv(path: str | Path) -> list[dict]:
    """``sweep.csv`` as a list of dicts; numbers parsed (empty cells are None)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out = {}
            for k, v in r.items():
                if k == "error":
                    out[k] = v or None
                elif v == "":
                    out[k] = None
                else:
                    pv = scenario_mod.parse_value(v)
                    out[k] = int(pv) if k in INTEGER_METRICS and isinstance(pv, float) else pv
            rows.append(out)
    return rows


# ---------------------------------------------------------------- the sweep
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


def _validate(scn_points: list, mds: dict) -> None:
    """Each point's start values: known, settable, of the right type, and (the project's FMUs)
    valid physics and tuning (cosim.runner.check_physics; each distinct set of values once)."""
    from .fmu import coerce
    from .runner import check_physics

    checked: set[str] = set()
    for point, scn in scn_points:
        values: dict[str, dict] = {}
        for inst_name, inst in scn.instances.items():
            values[inst_name] = {}
            md = mds[inst_name]
            for pname, p in inst.parameters.items():
                v = md.get(pname)
                where = f"point {point.index} ({', '.join(point.overrides())})" if point is not None else "scenario"
                if v is None:
                    from .errors import did_you_mean

                    raise UserError(f"{p.origin}: {inst.fmu} has no variable {pname!r}{did_you_mean(pname, md)}")
                if v.causality not in ("parameter", "input"):
                    raise UserError(f"{p.origin}: {inst_name}.{pname} is {v.causality}, not a parameter")
                try:
                    values[inst_name][pname] = coerce(v, p.value, p.origin)
                except UserError as e:
                    raise UserError(f"{where}: {e}") from None
        for inst_name, given in values.items():
            key = repr((inst_name, sorted(map(repr, given.items()))))
            if key in checked:
                continue
            checked.add(key)
            try:
                check_physics(scn, {inst_name: given})
            except UserError as e:
                where = f"point {point.index} ({', '.join(point.overrides())}): " if point is not None else ""
                raise UserError(f"{where}{e}") from None


def run_sweep(scenario: str, *, grid=(), random=(), samples: int | None = None, seed: int = 0,
              duration: float | None = None, out: str | Path = "sweep", workers: int | None = None,
              scheduler: str | None = None, overrides=(), fmu_dir: str | Path = "build", auto_build: bool = True,
              progress: bool = True, figures: bool = True, transient: float = DEFAULT_TRANSIENT,
              fall_angle_deg: float = DEFAULT_FALL_DEG, retry_failed: bool = False,
              controller: str = "native") -> SweepResult:
    """Run the sweep; ``grid``: [(name, values)], ``random``: [(name, Dist)] (see
    :func:`parse_grid`, :func:`parse_random`).  Returns a :class:`SweepResult`; writes ``out``."""
    from .fmu import read_fmu_description
    from .runner import resolve_fmus

    t_start = time.perf_counter()
    grid, random = list(grid), list(random)
    if not grid and not random:
        raise UserError("nothing to sweep: give --grid NAME=V1,V2,... and/or --random NAME=DIST")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration must be > 0, got {duration!r}")
    if not (math.isfinite(transient) and transient >= 0):
        raise UserError(f"--transient must be >= 0, got {transient!r}")
    if not (0 < fall_angle_deg < 180):
        raise UserError(f"--fall-angle must be in (0, 180) deg, got {fall_angle_deg!r}")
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
    fmu_paths = resolve_fmus(scn0, fmu_dir, auto_build, controller=controller)
    # a point that sets structural controller values (m, weights) runs its own native variant
    point_paths = {p.id: resolve_fmus(s, fmu_dir, auto_build, controller=controller) for p, s in scn_points}
    mds = {n: {v.name: v for v in read_fmu_description(p, n).modelVariables} for n, p in fmu_paths.items()}
    _validate([(None, scn0), *scn_points], mds)
    for p, s in scn_points:  # a point may not change the FMU files
        if any(s.instances[n].fmu != scn0.instances[n].fmu for n in s.instances):
            raise UserError(f"point {p.index}: the FMU of an instance cannot be swept")

    out = Path(out)
    try:
        (out / "points").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {out}: {e.strerror}") from None
    identity = {"scenario": str(path.resolve()), "scenario_sha": hashlib.sha256(path.read_bytes()).hexdigest(),
                "overrides": base, "transient": transient, "fall_angle_deg": fall_angle_deg}
    manifest_path = out / "sweep.json"
    if manifest_path.is_file():
        try:
            old = json.loads(manifest_path.read_text()).get("identity")
        except (OSError, json.JSONDecodeError):
            old = None
        if old is not None and old != identity:
            diff = sorted(k for k in identity if old.get(k) != identity[k])
            raise UserError(f"{out} holds a sweep with other settings ({', '.join(diff)} differ); "
                            "use another --out folder or delete that one")
    files: dict[Path, dict] = {}  # FMU file -> its task entry, hashed once however many points use it

    def fmu_files(paths: dict) -> dict:
        for q in paths.values():
            if q not in files:
                files[q] = {"name": Path(q).name, "sha": _sha256(q), "path": str(Path(q).resolve())}
        return {n: files[q] for n, q in paths.items()}

    fmus = fmu_files(fmu_paths)
    names = [n for n, _ in grid] + [n for n, _ in random]
    has_sample = bool(random)
    manifest = {"identity": identity, "scenario": scn0.name, "grid": [[n, v] for n, v in grid],
                "random": [[n, d.text] for n, d in random], "samples": samples, "seed": seed,
                "duration": scn0.duration, "points": len(points), "fmus": {n: f["sha"] for n, f in fmus.items()},
                "columns": columns(names, has_sample)}
    _write_json(manifest_path, manifest)

    # ---- resume: points already done in this folder
    records: dict[str, dict] = {}
    for p in points:
        f = out / "points" / f"{p.id}.json"
        if f.is_file():
            try:
                rec = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            if rec.get("key") == p.key and not rec.get("infra") and not (retry_failed and rec.get("error")):
                records[p.id] = rec
    todo = [p for p in points if p.id not in records]
    result = SweepResult(out, points, records, skipped=len(records))
    csv_path = out / "sweep.csv"
    result.csv_path = csv_path
    by_id = {p.id: p for p in points}
    header = columns(names, has_sample)

    def write_all(path: Path) -> None:
        """Every recorded point, in point order."""
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for p in points:
                if p.id in records:
                    w.writerow(_row(p, records[p.id], names, has_sample))

    write_all(csv_path)

    tasks = []
    for p in todo:
        tasks.append({"id": p.id, "key": p.key, "raw": raw, "source": str(path), "base": base,
                      "overrides": p.overrides(), "fmus": fmu_files(point_paths[p.id]), "transient": float(transient),
                      "fall_angle": math.radians(fall_angle_deg)})
    bar = SweepProgress(f"sweep {scn0.name}", len(todo)) if progress and todo else None
    if progress and records:
        print(f"cosim sweep: {len(records)} of {len(points)} points already done in {out}/; skipped",
              file=sys.stderr)

    def finished(rec: dict) -> None:
        p = by_id[rec["id"]]
        rec["params"] = {k: _jsonable(v) for k, v in p.params.items()}
        rec["sample"] = p.sample
        rec["index"] = p.index
        if not rec.get("infra"):
            _write_json(out / "points" / f"{p.id}.json", rec)
        records[p.id] = rec
        result.ran += 1
        with open(csv_path, "a", newline="") as f:
            csv.writer(f).writerow(_row(p, rec, names, has_sample))
        if bar is not None:
            bar.update(bool(rec.get("error")))

    interrupted = False
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if _main_thread() else None  # like SIGINT
    try:
        if tasks:
            if scheduler:
                _run_dask(scheduler, tasks, finished)
            else:
                _run_local(tasks, workers, finished)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if bar is not None:
            bar.close()
        part = csv_path.with_name("sweep.csv.part")  # the final sweep.csv replaces the appended one at once
        write_all(part)
        os.replace(part, csv_path)
    if interrupted:
        raise KeyboardInterrupt
    result.failed = sum(1 for r in records.values() if r.get("error"))
    result.infra = sum(1 for r in records.values() if r.get("infra"))
    result.fell = sum(1 for r in records.values() if not r.get("error") and (r.get("metrics") or {}).get("fell"))
    if figures:
        from .sweep_plots import write_sweep_figures

        rows = read_sweep_csv(csv_path)
        result.figures = write_sweep_figures(rows, names=[n for n, _ in grid], random=[n for n, _ in random],
                                             out_dir=out, title=f"{scn0.name}, {scn0.duration:g} s")
    result.wall_time = time.perf_counter() - t_start
    manifest.update({"ran": result.ran, "skipped": result.skipped, "failed": result.failed, "fell": result.fell,
                     "figures": [p.name for p in result.figures], "wall_time_s": result.wall_time})
    _write_json(manifest_path, manifest)
    return result


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run_local(tasks: list[dict], workers: int | None, finished) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = workers or cpus
    n = max(1, min(n, len(tasks)))
    ctx = multiprocessing.get_context("spawn")
    saved = {k: os.environ.get(k) for k in _SINGLE_THREAD}
    os.environ.update({k: v for k, v in _SINGLE_THREAD.items() if saved[k] is None})  # as Dask workers do
    ex = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init)
    try:
        futs = {ex.submit(run_point, t): t for t in tasks}
        for f in as_completed(futs):
            try:
                rec = f.result()
            except Exception as e:  # noqa: BLE001 - a worker died: record, retried on rerun
                t = futs[f]
                rec = {"id": t["id"], "key": t["key"], "error": f"worker failed: {_one_line(e)}", "infra": True,
                       "metrics": point_metrics(_empty_cols(), 0.002, None, error="worker failed")}
            finished(rec)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        workers_now = multiprocessing.active_children()
        for p in workers_now:  # SIGTERM: each worker ends its point after the current step, closing its FMUs
            p.terminate()
        for p in workers_now:
            p.join(WORKER_STOP_TIMEOUT)
            if p.is_alive():
                p.kill()
        raise
    finally:
        ex.shutdown(wait=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


WORKER_STOP_TIMEOUT = 10.0  # s a worker is given to end its point after SIGTERM before it is killed
_WORKER_STOP: list[str] = []  # set by SIGTERM in a local worker; polled by the master once per step


def _worker_init() -> None:
    """A terminal's Ctrl-C reaches the whole process group: the workers ignore it and leave it to
    the parent (the interrupt would otherwise land in the FMU and fail the point).  The parent
    stops them with SIGTERM, which only sets a flag: the point ends after its current step."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, _frame: _WORKER_STOP.append(signal.Signals(signum).name))


def _raise_interrupt(signum, _frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _run_dask(address: str, tasks: list[dict], finished) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: pip install 'ihmpc-pendulum[dask]' "
                        "(or pip install dask distributed)") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address}: {_one_line(e)}") from None
    try:
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise UserError(f"no Dask worker connected to {address} within 60 s") from None
        files = {f["sha"]: f["path"] for t in tasks for f in t["fmus"].values()}  # each FMU (or variant) once
        blobs = {sha: Path(path).read_bytes() for sha, path in files.items()}
        [blob_future] = client.scatter([blobs], broadcast=True, hash=False)
        futs = {}
        for t in tasks:
            futs[client.submit(run_point, t, blob_future, pure=False)] = t
        try:
            for f in as_completed(futs):
                try:
                    rec = f.result()
                except Exception as e:  # noqa: BLE001 - KilledWorker, lost connection: retried on rerun
                    t = futs[f]
                    rec = {"id": t["id"], "key": t["key"], "error": f"task failed on the cluster: {_one_line(e)}",
                           "infra": True, "metrics": point_metrics(_empty_cols(), 0.002, None, error="task failed")}
                finished(rec)
        except BaseException:
            client.cancel(list(futs))
            raise
    finally:
        client.close()


# ---------------------------------------------------------------- CLI
def _cli(args) -> int:
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if _main_thread() else None  # like Ctrl-C
    try:
        return _cli_sweep(args)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _cli_sweep(args) -> int:
    grid = [parse_grid(g) for g in args.grid]
    random = [parse_random(r) for r in args.random]
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler and not re.match(r"^[a-z]+://", args.scheduler):
        raise UserError(f"--scheduler {args.scheduler}: expected an address like tcp://HOST:PORT")
    out = Path(args.out) if args.out else Path("results") / f"sweep-{Path(args.scenario).stem}"
    res = run_sweep(args.scenario, grid=grid, random=random, samples=args.samples, seed=args.seed,
                    duration=args.duration, out=out, workers=args.workers, scheduler=args.scheduler,
                    overrides=args.set, fmu_dir=args.fmu_dir, auto_build=not args.no_build,
                    progress=not args.quiet, figures=not args.no_figures, transient=args.transient,
                    fall_angle_deg=args.fall_angle, retry_failed=args.retry_failed, controller=args.controller)
    n = len(res.points)
    print(f"cosim sweep: {n} points: {res.ran} run, {res.skipped} already done, {res.failed} failed, "
          f"{res.fell} fell; {res.wall_time:.1f} s", file=sys.stderr)
    print(f"wrote {res.csv_path}" + "".join(f", {p.name}" for p in res.figures))
    if res.infra:
        print(f"cosim sweep: error: {res.infra} points could not run (a worker process failed; see the error column); "
              "rerun the same command to retry them", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    """Add ``cosim sweep`` to the CLI's subparsers."""
    from .options import add_fmu_options

    s = sub.add_parser("sweep", help="run a scenario many times: parameter grid x Monte Carlo, local pool or Dask",
                       description="Each point is one full co-simulation with --set-style overrides. "
                                   "DIST: uniform(a,b), normal(mu,sigma), lognormal(mu,sigma), loguniform(a,b), "
                                   "randint(a,b), choice(v1,v2,...).")
    s.add_argument("scenario", help="a shipped scenario (paper, balance) or a .toml file")
    s.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="swept parameter and its values (or A:B:STEP), names as in --set; repeatable (cartesian)")
    s.add_argument("--random", action="append", default=[], metavar="NAME=DIST",
                   help="random parameter, e.g. plant.Beq_scale=uniform(0.5,2); repeatable")
    s.add_argument("--samples", type=int, help="random draws per grid point (default 1)")
    s.add_argument("--seed", type=int, default=0, help="seed of the random draws (default 0)")
    s.add_argument("--duration", type=float, help="simulated seconds of each point (default: the scenario's)")
    s.add_argument("--out", help="output folder (default results/sweep-<scenario>/); rerun to resume")
    s.add_argument("--workers", type=int, help="local worker processes (default: the CPUs available)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed scheduler")
    add_fmu_options(s, "override for every point, as in cosim run (e.g. controller.tuning=paper)")
    s.add_argument("--transient", type=float, default=DEFAULT_TRANSIENT,
                   help=f"s after each set-point change left out of the steady state (default {DEFAULT_TRANSIENT})")
    s.add_argument("--fall-angle", type=float, default=DEFAULT_FALL_DEG, metavar="DEG",
                   help=f"|alpha| after the catch that counts as fallen (default {DEFAULT_FALL_DEG:g} deg)")
    s.add_argument("--retry-failed", action="store_true", help="rerun points recorded with an error")
    s.add_argument("--no-figures", action="store_true", help="skip figure7.png and robustness.png")
    s.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    s.set_defaults(func=_cli)
