"""Closed-loop study of the IHMPC tuning on the nonlinear pendulum (seed Eq. 1).

``run_balance`` is the minimal balance loop: IHMPC + KalmanFilter + PendulumSimulator at
dt = 2 ms.  Each sample: measure (theta, alpha), Kalman-correct, solve Problem 1, apply
Vm = u_prev + du[0] for one step, Kalman-predict with the applied du.

Run ``python benchmarks/study_tuning.py`` to print the sweep over m for ``Tuning.paper()``
and for the shipped ``Tuning()`` (nominal plant and rig-like mismatch),
``--slack-sweep`` for the paper weights with S_un, S_i scaled by 10^k, and
``--mismatch-study`` for the mean arm error under full mismatch: its decomposition by
mismatch component, friction scaling, the Kalman Qk sweep and the long-half-period run.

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

``--mismatch-study`` (m = 9; "mean err" = mean theta - ref over the last 2 s of each 5 s half
period, i.e. 3-5 s after each 40 deg step, worst half; alpha std over the last 2 s; the limit
cycle is chaotic, so the last digit moves with round-off and the noise seed):

* Components (default tuning), mean err / alpha std in deg: nominal 0.00 / 0.00; quantization
  + noise 0.01 / 0.07; + Coulomb 0.38 / 0.47; + dead zone 0.62 / 0.24; Coulomb + dead zone
  without quantization or noise 2.87 / 1.50; full 1.74 / 1.18 (the encoder noise dithers the
  friction).
* Friction (Coulomb and dead zone together) x 0.25 / 0.5 / 1 / 2: mean err 0.24 / 0.58 / 1.74 /
  8.25 deg, alpha std 0.10 / 0.29 / 1.18 / 2.53 deg: set by the friction band.
* Hardly by the estimator's disturbance model: Qk on x_s(theta) 1e-5 / 1e-1: 1.57 / 1.94; on
  x_st 1e-5 / 1e-1: 1.54 / 1.77; nor by Qy_theta 10 (1.58) or R 0.03 (1.36, alpha std 0.82).
* It is a slow, overshooting approach, not an offset: with 20 s half periods the arm overshoots
  by about 4 deg 2.5-3.5 s after the step, and from 4 s after each step on the mean over every
  2 s window is within +-0.19 deg (limit cycle: alpha std 1.1-1.2 deg, theta std 1.3 deg).
* The ratio Qk(x_i) / Qk(x_un) trades the speed of that approach against the limit-cycle
  amplitude (mean err / alpha std, deg): default (1, 1) 1.74 / 1.18; x_un 0.3: 0.71 / 1.25;
  0.2: 0.48 / 1.49; 0.1: 0.35 / 1.64 (3 noise seeds: <= 0.35 / 1.60-1.64); 0.01: 0.10 / 1.88;
  x_un 100: 4.73 / 0.33; x_i 0.01: 4.77 / 0.62; x_un and x_i both 0.1: 1.60 / 1.17.  No Qk is
  better on both, so ``Tuning()`` keeps Qk(x_un) = 1; nominal is unchanged by x_un 0.1 (alpha
  max 1.63 vs 1.71 deg, zero final error).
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


def mean_errors(res, period=10.0, window=2.0):
    """Mean theta - ref (deg, true angles) over the last ``window`` s of each half period."""
    t, e = res["t"], np.degrees(res["theta_true"] - res["theta_ref"])
    out = []
    for h in range(int(round(t[-1] / (period / 2)))):
        w = (t >= (h + 1) * period / 2 - window) & (t < (h + 1) * period / 2)
        out.append(float(np.mean(e[w])))
    return out


def _qk(xs_theta=1e-3, xs_alpha=1e-6, st=1e-3, un=1.0, i=1.0):
    """Diagonal Kalman Qk in the OPOM order [x_s (2), x_st (4), x_un (2), x_i (1)]."""
    return np.diag([xs_theta, xs_alpha, st, st, st, st, un, un, i])


def mismatch_study(p, x0, full):
    ref, dur = square_wave(), 20.0

    def line(label, tun, mm):
        res = run_balance(p, tun, x0, ref, dur, mismatch=mm)
        s = summarize(res)
        errs = ", ".join(f"{e:+.2f}" for e in mean_errors(res))
        print(f"{label:34s} fell={s['fell']!s:5s} mean err/half [deg]=[{errs}]  alpha std={s['alpha_std_tail_deg']:.2f}"
              f"  |alpha|max={s['alpha_max_deg']:.2f}", flush=True)

    rig = Mismatch.rig_like(p)
    for label, mm in (("nominal", None), ("quantization + noise", rig),
                      ("+ Coulomb", rig.replace(tau_coulomb=5e-3)), ("+ dead zone", rig.replace(V_deadzone=0.1)),
                      ("Coulomb + dead zone, no quantization", Mismatch(tau_coulomb=5e-3, V_deadzone=0.1)),
                      ("full", full)):
        line(label, Tuning(), mm)
    for k in (0.25, 0.5, 2.0):
        line(f"full, friction x {k:g}", Tuning(), full.replace(tau_coulomb=5e-3 * k, V_deadzone=0.1 * k))
    for label, kw in (("Qk x_s(theta) 1e-5", dict(xs_theta=1e-5)), ("Qk x_s(theta) 1e-1", dict(xs_theta=1e-1)),
                      ("Qk x_st 1e-5", dict(st=1e-5)), ("Qk x_st 1e-1", dict(st=1e-1)),
                      ("Qk x_un 0.3", dict(un=0.3)), ("Qk x_un 0.2", dict(un=0.2)), ("Qk x_un 0.1", dict(un=0.1)),
                      ("Qk x_un 0.01", dict(un=0.01)), ("Qk x_un 100", dict(un=100.0)), ("Qk x_i 0.01", dict(i=0.01)),
                      ("Qk x_un 0.1, x_i 0.1", dict(un=0.1, i=0.1))):
        line(f"full, {label}", Tuning(Qk=_qk(**kw)), full)
    line("full, Qy_theta 10", Tuning(Qy=np.diag([10.0, 600.0])), full)
    line("full, R 0.03", Tuning(R=0.03), full)
    line("nominal, Qk x_un 0.1", Tuning(Qk=_qk(un=0.1)), None)
    res = run_balance(p, Tuning(), x0, square_wave(period=40.0), 40.0, mismatch=full)
    t, e = res["t"], np.degrees(res["theta_true"] - res["theta_ref"])
    means = [float(np.mean(e[(t >= a) & (t < a + 2.0)])) for a in range(0, 40, 2)]
    print("full, 20 s half periods, mean err per 2 s window [deg]: " + ", ".join(f"{m:+.2f}" for m in means))
    return 0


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
    if "--mismatch-study" in argv:
        return mismatch_study(p, x0, mism)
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
