"""The points of a sweep: ``--grid`` values, ``--random`` distributions and their draws.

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

Points are the cartesian product of the ``--grid`` parameters (the first varies slowest) and, for
each grid point, ``--samples`` draws of the ``--random`` parameters.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import zlib
from dataclasses import dataclass

import numpy as np

from .. import scenario as scenario_mod
from ..errors import UserError, did_you_mean

MAX_POINTS = 100_000  # points of one sweep (each a full co-simulation): checked before any is generated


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


@dataclass
class Point:
    """One co-simulation of the sweep: parameter values (grid, then random) and the sample."""

    index: int
    params: dict
    sample: int | None = None

    @property
    def key(self) -> str:
        """Canonical text of the parameter values (and sample): the resume key."""
        return json.dumps({"params": sorted([k, jsonable(v)] for k, v in self.params.items()),
                           "sample": self.sample}, sort_keys=True)

    @property
    def id(self) -> str:
        return hashlib.sha1(self.key.encode()).hexdigest()[:16]

    def overrides(self) -> list[str]:
        return [f"{k}={scenario_mod._toml_value(v)}" for k, v in self.params.items()]


def jsonable(v):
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
