"""Closed-loop study of the IHMPC tuning on the nonlinear pendulum (seed Eq. 1).

``run_balance`` is the minimal balance loop: IHMPC + KalmanFilter + PendulumSimulator at
dt = 2 ms.  Each sample: measure (theta, alpha), Kalman-correct, solve Problem 1, apply
Vm = u_prev + du[0] for one step, Kalman-predict with the applied du.

Run ``python benchmarks/study_tuning.py`` to print the sweep over m for ``Tuning.paper()``
and for the shipped ``Tuning()`` (nominal plant and rig-like mismatch), and
``--slack-sweep`` for the paper weights with S_un, S_i scaled by 10^k.

Measured here (SRV02 + ROTPEN preset, alpha0 = 3 deg, +-20 deg square wave, period 10 s, 20 s;
"mismatch" = Mismatch.rig_like + 5e-3 N.m Coulomb + 0.1 V dead zone + 1.5 x Beq):

* ``Tuning.paper()`` falls (|alpha| > 45 deg) at 0.43-0.62 s for every m in 3, 5, ..., 15,
  nominal and with mismatch.  Scaling its S_un, S_i by 10 / 100 still falls (0.67 s /
  2.6 s); by 1e3 or more it balances (alpha max 1.55-1.78 deg, zero final arm error).
* ``Tuning()`` (S_un = diag(1e6, 1e8), S_i = 1e6, Q_Kalman small on x_s and x_st), nominal:
  m = 9: alpha max 1.71 deg after 1 s, final arm error 0.00 deg each half period;
  alpha max grows with m (2.60 at m = 11, 3.82 at 13, 5.25 at 15: the chapter's Figure 7
  trend); m <= 5 cannot complete the 40 deg steps within the half period with |du| <= 1 V.
  With mismatch, m = 9: stable, limit cycle of about 3 Hz (alpha std 1.16 deg over the last
  2 s, alpha max 2.44 deg), mean arm error <= 1.5 deg over the last 2 s of each half period.
  With Q_Kalman = I_9 instead, the same loop has alpha std 2.0 deg and mean error 3.8 deg.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from ihmpc_fmu import IHMPC, OPOM, KalmanFilter, Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch, PendulumSimulator


def square_wave(amplitude=0.3490658503988659, period=10.0, delay=0.0):
    """theta_ref(t): 0 until ``delay``, then +-amplitude (rad, default 20 deg) with the given period (starts +)."""

    def ref(t):
        if t < delay:
            return 0.0
        return amplitude if ((t - delay) % period) < period / 2 else -amplitude

    return ref


def run_balance(p, tuning, x0, theta_ref_fn, duration, mismatch=None, m=None, fall_deg=45.0):
    """Balance loop; returns a dict of arrays (t, theta, alpha, theta_ref, u, du, delta_y,
    delta_un, delta_i, status, cost, solve_time) and ``fell`` (bool; stops when |alpha| > fall_deg).
    """
    if m is not None:
        tuning = tuning.replace(m=m)
    model = OPOM.from_parameters(p, tuning.dt)
    ctrl = IHMPC(model, tuning)
    kf = KalmanFilter(model, tuning.Qk, tuning.Rk)
    sim = PendulumSimulator(p, x0=x0, dt=tuning.dt, mismatch=mismatch)
    n = int(round(duration / tuning.dt))
    out = {k: [] for k in ("t", "theta", "alpha", "theta_true", "alpha_true", "theta_ref", "u", "du",
                           "delta_y", "delta_un", "delta_i", "status", "cost", "solve_time")}
    u_prev = np.zeros(model.nu)
    y = sim.measure()
    fell = False
    for k in range(n):
        t = k * tuning.dt
        ref = theta_ref_fn(t)
        x = kf.correct(y)
        sol = ctrl.solve(x, u_prev, np.array([ref, 0.0]))
        du = sol.du[0]
        u = u_prev + du
        for key, val in (("t", t), ("theta", y[0]), ("alpha", y[1]), ("theta_true", sim.x[0]),
                         ("alpha_true", sim.x[1]), ("theta_ref", ref), ("u", u[0]), ("du", du[0]),
                         ("delta_y", sol.delta_y), ("delta_un", sol.delta_un), ("delta_i", sol.delta_i),
                         ("status", sol.status), ("cost", sol.cost), ("solve_time", sol.solve_time)):
            out[key].append(val)
        y = sim.step(float(u[0]))
        kf.predict(du)
        u_prev = u
        if abs(sim.x[1]) > math.radians(fall_deg) or not np.isfinite(sim.x).all():
            fell = True
            break
    res = {k: np.asarray(v) for k, v in out.items()}
    res["fell"] = fell
    return res


def summarize(res, period=10.0, settle=1.0, dt=0.002):
    """Numbers used in the report: alpha range after ``settle`` s, final error per half period."""
    t, alpha, theta, ref = res["t"], res["alpha_true"], res["theta_true"], res["theta_ref"]
    after = t >= settle
    amax = float(np.degrees(np.max(np.abs(alpha[after])))) if after.any() else float("nan")
    half = period / 2
    errs = []
    nh = int(t[-1] // half) if len(t) else 0
    for h in range(nh):
        w = (t >= (h + 1) * half - 0.25) & (t < (h + 1) * half - 0.01)
        if w.any():
            errs.append(float(np.degrees(np.max(np.abs(theta[w] - ref[w])))))
    tail = t >= t[-1] - 2.0 if len(t) else after
    osc = float(np.degrees(np.std(alpha[tail]))) if len(t) else float("nan")
    return dict(fell=bool(res["fell"]), t_end=float(t[-1]) if len(t) else 0.0, alpha_max_deg=amax,
                half_period_err_deg=errs, alpha_std_tail_deg=osc,
                du_max=float(np.max(np.abs(res["du"]))), u_max=float(np.max(np.abs(res["u"]))),
                slack_un_max_tail=float(np.max(np.abs(res["delta_un"][tail]))) if len(t) else float("nan"))


def main(argv=None):
    argv = list(argv or [])
    p = PendulumParameters.preset("srv02-rotpen")
    x0 = [0.0, math.radians(3.0), 0.0, 0.0]
    dur = 20.0
    ref = square_wave()
    if "--slack-sweep" in argv:
        for k in range(7):
            t = Tuning.paper()
            t = t.replace(Sun=t.Sun * 10.0**k, Si=t.Si * 10.0**k)
            s = summarize(run_balance(p, t, x0, ref, dur))
            print(f"paper, S_un and S_i x 1e{k}: fell={s['fell']!s:5s} t_end={s['t_end']:5.2f} "
                  f"|alpha|max={s['alpha_max_deg']:6.2f} deg", flush=True)
        return 0
    mism = Mismatch.rig_like(p).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
    for label, tun in (("paper", Tuning.paper()), ("default", Tuning())):
        for m in (3, 5, 7, 9, 11, 13, 15):
            for mm_label, mm in (("nominal", None), ("mismatch", mism)):
                s = summarize(run_balance(p, tun, x0, ref, dur, mismatch=mm, m=m))
                errs = ", ".join(f"{e:.2f}" for e in s["half_period_err_deg"])
                print(f"{label:8s} m={m:2d} {mm_label:8s} fell={s['fell']!s:5s} t_end={s['t_end']:5.2f} "
                      f"|alpha|max={s['alpha_max_deg']:7.2f} deg  alpha_std(last 2 s)={s['alpha_std_tail_deg']:.3f}"
                      f"  err/half [deg]=[{errs}]  |u|max={s['u_max']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
