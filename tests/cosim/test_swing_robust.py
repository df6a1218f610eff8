"""The swing-up catches in both co-simulation orders on random rig mismatches (docs/controller.md,
"Swing-up in both orders"; the study: benchmarks/study_robust.py)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import api

DRAWS, SEED, DURATION, CATCH_BY = 30, 20, 6.0, 10.0  # 6 s: the latest catch (3.9 s), then held 2 s


def rig_draws():
    """Coulomb 0-1e-2 N.m, dead zone 0-0.3 V, pendulum mass and length x0.85-1.15 (fixed seed)."""
    rng = np.random.default_rng(SEED)
    return [{"tau_coulomb": rng.uniform(0.0, 1e-2), "V_deadzone": rng.uniform(0.0, 0.3),
             "mp_scale": rng.uniform(0.85, 1.15), "Lp_scale": rng.uniform(0.85, 1.15)} for _ in range(DRAWS)]


@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_every_rig_draw_is_caught_within_10_s_and_held(fmu_dir, order):
    missed = []
    for plant in rig_draws():
        overrides = [f"scenario.duration={DURATION}", *(f"plant.{k}={float(v)!r}" for k, v in plant.items())]
        _, s = api.run("paper", overrides=overrides, order=order, fmu_dir=fmu_dir, figures=False)
        m = s["metrics"]
        if m["catch_time"] is None or m["catch_time"] > CATCH_BY or m["fell"]:
            missed.append((plant, m["catch_time"], m["fell"]))
    assert not missed, missed
