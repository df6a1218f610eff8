"""Tuning of the IHMPC controller (Problem 1) and its Kalman filter.

``Tuning.paper()`` is the chapter's section 4 verbatim; ``Tuning()`` is the shipped default,
verified on the nonlinear SRV02 + ROTPEN plant with mismatch (see ``benchmarks/study_tuning.py``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Tuning"]

# Shipped default: the chapter's weights, horizon and limits, with
#  - much larger slack weights on the terminal constraints of the unstable and integrating
#    states (Eqs. 9-10): the chapter's S_un = diag(1e2, 6e4), S_i = 1e2 let the pendulum fall
#    within 0.5 s on our model for every m in 3..15;
#  - a Kalman process noise that is small on x_s (output-disturbance integrators; alpha has no
#    physical offset) and on x_st: with Q_Kalman = I_9 the loop limit-cycles (alpha std 2 deg,
#    mean arm error 3.8 deg) on the rig-like mismatch, with this one alpha std 1.1 deg and
#    mean arm error <= 1.7 deg 3-5 s after each 40 deg step, within +-0.2 deg from 4-5 s on (the
#    friction slows the approach: no offset, a stick-slip limit cycle).  Lowering Qk(x_un) to
#    0.1-0.2 makes the approach faster (0.35-0.48 deg 3-5 s after the step) but the limit cycle
#    larger (alpha std 1.5-1.6 deg): a trade-off, not an improvement, so x_un stays at 1.
#    Nominal behaviour is the same (see benchmarks/study_tuning.py --mismatch-study).
# Upper bound of the control horizon, checked before anything is built.  Measured (2-core VM,
# best of 3): building the controller takes 0.03 s at m = 9, 0.14 s at m = 100, 0.54 s at 200,
# 2.2 s at 300 and 60 s at 2000 (m = 100000 never finishes); the chapter studies m = 3..15.
M_MAX = 100
_DEFAULT_SUN = (1e6, 1e8)
_DEFAULT_SI = 1e6
_DEFAULT_QK = (1e-3, 1e-6, 1e-3, 1e-3, 1e-3, 1e-3, 1.0, 1.0, 1.0)


def _matrix(name, value, n=None):
    """Square symmetric positive-definite matrix from a scalar, a 1-D diagonal or a 2-D array."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"tuning field {name!r} must be numeric, got {value!r}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"tuning field {name!r} contains NaN or inf: {value!r}")
    if a.ndim == 0:
        a = np.eye(1 if n is None else n) * float(a)
    elif a.ndim == 1:
        a = np.diag(a)
    elif a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"tuning field {name!r} must be a scalar, a 1-D diagonal or a square matrix, "
                         f"got shape {a.shape}")
    if a.size == 0:
        return a.reshape(0, 0)
    if not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise ValueError(f"tuning field {name!r} must be symmetric")
    a = 0.5 * (a + a.T)
    if np.min(np.linalg.eigvalsh(a)) <= 0.0:
        raise ValueError(f"tuning field {name!r} must be positive definite (eigenvalues "
                         f"{np.linalg.eigvalsh(a)})")
    return a


def _vector(name, value):
    try:
        a = np.atleast_1d(np.array(value, dtype=float)).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"tuning field {name!r} must be numeric, got {value!r}") from None
    if np.any(np.isnan(a)):
        raise ValueError(f"tuning field {name!r} contains NaN: {value!r}")
    return a


@dataclass
class Tuning:
    """Weights, horizon and limits of Problem 1 plus the Kalman covariances.

    Matrices accept a scalar (times identity), a 1-D diagonal, or a full matrix; all are
    stored as 2-D arrays.  Shapes are checked against a model by ``IHMPC`` / ``KalmanFilter``.

    Fields
    ------
    m : int            control horizon (moves), 1 .. M_MAX (100)
    dt : float         sample time, s
    Qy : (ny, ny)      output weight, 1/rad^2
    R : (nu, nu)       move weight, 1/V^2
    Sy : (ny, ny)      weight of the slack delta_y (Eq. 8)
    Sun : (nun, nun)   weight of the slack delta_un (Eq. 9)
    Si : (ni, ni)      weight of the slack delta_i (Eq. 10)
    du_max : (nu,)     move limit |du| <= du_max, V (> 0)
    u_min, u_max : (nu,)  input limits, V (u_min < u_max; +-inf allowed)
    Qk : (nx, nx)      Kalman process-noise covariance (on the OPOM state)
    Rk : (ny, ny)      Kalman measurement-noise covariance, rad^2
    """

    m: int = 9
    dt: float = 0.002
    Qy: np.ndarray = field(default_factory=lambda: np.diag([1.0, 600.0]))
    R: np.ndarray = field(default_factory=lambda: np.array([[0.098]]))
    Sy: np.ndarray = field(default_factory=lambda: np.diag([1e5, 1e4]))
    Sun: np.ndarray = field(default_factory=lambda: np.diag(_DEFAULT_SUN))
    Si: np.ndarray = field(default_factory=lambda: np.array([[_DEFAULT_SI]]))
    du_max: np.ndarray = field(default_factory=lambda: np.array([1.0]))
    u_min: np.ndarray = field(default_factory=lambda: np.array([-12.0]))
    u_max: np.ndarray = field(default_factory=lambda: np.array([12.0]))
    Qk: np.ndarray = field(default_factory=lambda: np.diag(_DEFAULT_QK))
    Rk: np.ndarray = field(default_factory=lambda: 2.4e-6 * np.eye(2))

    def __post_init__(self):
        m = self.m
        if isinstance(m, bool) or not isinstance(m, int | np.integer):
            if isinstance(m, float) and math.isfinite(m) and m == int(m):
                m = int(m)
            else:
                raise ValueError(f"tuning field 'm' (control horizon) must be a whole number, got {m!r}")
        if not 1 <= m <= M_MAX:
            raise ValueError(f"tuning field 'm' (control horizon) must be in 1..{M_MAX}, got {m!r}")
        self.m = int(m)
        try:
            dt = float(self.dt)
        except (TypeError, ValueError):
            raise ValueError(f"tuning field 'dt' must be a number, got {self.dt!r}") from None
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"tuning field 'dt' (sample time) must be finite and > 0, got {self.dt!r}")
        self.dt = dt
        self.Qy = _matrix("Qy", self.Qy)
        self.R = _matrix("R", self.R)
        self.Sy = _matrix("Sy", self.Sy)
        self.Sun = _matrix("Sun", self.Sun)
        self.Si = _matrix("Si", self.Si)
        self.Qk = _matrix("Qk", self.Qk)
        self.Rk = _matrix("Rk", self.Rk)
        self.du_max = _vector("du_max", self.du_max)
        self.u_min = _vector("u_min", self.u_min)
        self.u_max = _vector("u_max", self.u_max)
        if np.any(~(self.du_max > 0)):
            raise ValueError(f"tuning field 'du_max' must be > 0, got {self.du_max}")
        if self.u_min.shape != self.u_max.shape:
            raise ValueError(f"tuning fields 'u_min' {self.u_min.shape} and 'u_max' {self.u_max.shape} "
                             "must have the same length")
        if np.any(~(self.u_min < self.u_max)):
            raise ValueError(f"tuning field 'u_min' must be < 'u_max', got u_min={self.u_min}, "
                             f"u_max={self.u_max}")
        if self.du_max.shape != self.u_min.shape and self.du_max.size != 1:
            raise ValueError(f"tuning field 'du_max' has length {self.du_max.size}, 'u_min' {self.u_min.size}")

    @classmethod
    def paper(cls) -> Tuning:
        """The chapter's section 4 tuning, verbatim (dt 2 ms, m = 9, S_un = diag(1e2, 6e4), S_i = 1e2)."""
        return cls(
            m=9, dt=0.002, Qy=np.diag([1.0, 600.0]), R=0.098, Sy=np.diag([1e5, 1e4]),
            Sun=np.diag([1e2, 6e4]), Si=1e2, du_max=1.0, u_min=-12.0, u_max=12.0,
            Qk=np.eye(9), Rk=2.4e-6 * np.eye(2),
        )

    def replace(self, **changes) -> Tuning:
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)
