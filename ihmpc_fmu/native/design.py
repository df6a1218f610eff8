"""The controller's design data for the native runtime: one file, written here, read by C.

``design_arrays(controller)`` collects everything ``PendulumController`` computes at construction
(OPOM, condensed QP, terminal weight, Kalman gain, catch-time estimator map, model constants,
limits, swing-up and catch settings); ``write_design(path, controller)`` stores it in the layout
below, ``read_design(path)`` reads it back (what ``c/ihmpc_data.c`` does in C).

Layout (all little-endian; version 1)::

    header, 32 bytes
      0  char[8]  magic "IHMPCDAT"
      8  uint32   version (1)
     12  uint32   number of entries n
     16  uint64   body length in bytes (everything after the header)
     24  uint32   CRC-32 (IEEE 802.3, as zlib.crc32) of the body
     28  uint32   0
    body
      n entries of 32 bytes: char[20] name (NUL-padded), uint32 rows, uint32 cols,
                             uint32 offset of the first value, in doubles from the start of the data
      data: IEEE-754 float64 values, each entry's matrix row-major

Integers (sizes, counts, modes) are stored as exactly representable doubles.  ``limits``,
``swing`` and ``start_mode`` are defaults: the runtime lets the host override them at
initialization; everything else is structural (``gate``: the ``MeasurementBounds`` of
``ihmpc_fmu.measurement``, theta_max alpha_max theta_move alpha_move theta_quantum alpha_quantum).
``travel`` ([theta_max, number of travel points]) is there only with an arm-travel limit
(``Tuning.theta_max`` finite), ``move`` ([move_time, acc_min, acc_max, rate]) only with shaped
set-point steps (``Tuning.move_time`` > 0).
``law`` (absent: 0) is the balance law: 0 the IHMPC, 1 the LQ-MPC + Kalman filter (``lq_*`` entries,
:func:`lqmpc_arrays`), 2 the LQR (``lqr_*``, :func:`lqr_arrays`); a baseline's design carries the IHMPC
design of the same tuning too (the supervisor and its data are the IHMPC runtime's; the law replaces its
balance step), and takes its limits from the settings as ``ihmpc_fmu.blocks.law_limits`` does.
``A B C Qbar``, the ``tuning_*`` weights and ``model_params`` record what the design was made from;
the runtime does not read them.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ..baseline import LQRBalance
from ..controller import IHMPCBalance, PendulumController
from ..ihmpc import DAQP_SETTINGS
from ..lqmpc import LQMPCBalance

MAGIC = b"IHMPCDAT"
VERSION = 1
HEADER = struct.Struct("<8sIIQII")
ENTRY = struct.Struct("<20sIII")

#: order of the values in the ``swing`` entry (SwingUpSettings fields)
SWING_FIELDS = ("mu", "acc_max", "k_theta", "k_theta_dot", "v_max", "E_ref", "catch_angle", "catch_rate",
                "fall_angle", "velocity_cutoff", "max_bad_samples", "E_raise_max")
#: order of the values in the ``dims`` entry
DIM_FIELDS = ("nx", "ny", "nu", "m", "nst", "nun", "ni", "nc", "horizon")
#: order of the values in the ``model_params`` entry (PendulumParameters fields; informational)
PARAMETER_FIELDS = ("Rm", "kt", "km", "Kg", "eta_g", "eta_m", "Jeq", "Beq", "mp", "Lp", "r", "g")
#: the ``law`` entry's codes (ihmpc_runtime.h IHMPC_LAW_*)
LAW_CODES = {"ihmpc": 0, "lqmpc": 1, "lqr": 2}
#: the runtime's size caps (ihmpc_runtime.h IHMPC_MAX_NX, IHMPC_MAX_NC, IHMPC_MAX_DELAY): every documented
#: value fits (m <= 100: nc <= 212; io_delay <= 32); a design beyond them is refused before the run
MAX_NX, MAX_NC, MAX_DELAY = 32, 256, 32
#: the longest LQ-MPC horizon the runtime takes (LQMPC_MAX_N of c/lqmpc_law.h; LQMPCBalance's own bound)
LQMPC_MAX_N = 200


def lqmpc_arrays(law: LQMPCBalance) -> dict:
    """The LQ-MPC's constants (``c/lqmpc_law.c``): its model, filter gain and fixed-order QP data."""
    return {"lq_dims": [law.horizon], "lq_Ad": law.Ad, "lq_Bd": law.Bd, "lq_C": law.C, "lq_L": law.L,
            "lq_Mz": law._Mz, "lq_PG": law._PG, "lq_GPG": law._GPG, "lq_G": law._G, "lq_H2": 2.0 * law.H,
            "lq_sums": law._sums, "lq_cost": law.cost_map}


def lqr_arrays(law: LQRBalance) -> dict:
    """The LQR's constants (``c/lqr_law.c``): its gain and its velocity filters' coefficient."""
    return {"lqr_K": law.K, "lqr_vel": [law.vel_theta.k]}


def check_sizes(nx: int, m: int, nc: int, io_delay: int, horizon: int | None = None) -> None:
    """ValueError naming the parameter when a design is larger than the runtime takes (it would refuse it at
    initialization)."""
    if nc > MAX_NC:
        raise ValueError(f"parameter 'm' = {m}: the native runtime takes QPs of up to {MAX_NC} rows, this one has "
                         f"{nc} (nc = 2 m - 1, + 1 + 2 per travel point)")
    if nx > MAX_NX:
        raise ValueError(f"parameter 'realization': an OPOM of order {nx}, the native runtime takes up to {MAX_NX}")
    if io_delay > MAX_DELAY:
        raise ValueError(f"parameter 'io_delay' = {io_delay}: the native runtime takes up to {MAX_DELAY} samples")
    if horizon is not None and not 1 <= horizon <= LQMPC_MAX_N:
        raise ValueError(f"LQ-MPC horizon = {horizon}: the native runtime takes 1..{LQMPC_MAX_N}")


def _law_arrays(c: PendulumController) -> tuple[IHMPCBalance, dict]:
    """(the IHMPC whose design the runtime carries, the law's entries) of ``c``."""
    law = c.law
    if isinstance(law, IHMPCBalance):
        return law, {}
    if not isinstance(law, (LQMPCBalance, LQRBalance)):
        raise ValueError(f"the native runtime runs the IHMPC, LQ-MPC and LQR balance laws, not {type(law).__name__}")
    ihmpc = IHMPCBalance(c.params, c.tuning)
    if isinstance(law, LQMPCBalance):
        return ihmpc, {"law": [LAW_CODES["lqmpc"]], **lqmpc_arrays(law)}
    return ihmpc, {"law": [LAW_CODES["lqr"]], **lqr_arrays(law)}


def design_arrays(controller: PendulumController) -> dict[str, np.ndarray]:
    """Every constant of ``controller`` the runtime needs, as named 2-D float arrays."""
    c = controller
    ih, law_entries = _law_arrays(c)
    mpc, kf, md = ih.mpc, ih.kf, ih.model
    if mpc.terminal != "slacked":
        raise ValueError("the native runtime solves the slacked Problem 1 only (terminal='slacked')")
    if (md.nu, md.ny, md.nun, md.ni) != (1, 2, 2, 1):
        raise ValueError(f"the native runtime is for the rotary pendulum (nu 1, ny 2, nun 2, ni 1), got {md}")
    horizon = ih._handover.shape[1] // md.ny
    p, s, t = c.params, c.swing, c.tuning
    dims = (md.nx, md.ny, md.nu, mpc.m, md.nst, md.nun, md.ni, mpc._nc, horizon)
    check_sizes(md.nx, mpc.m, mpc._nc, c.tuning.io_delay, c.law.horizon if isinstance(c.law, LQMPCBalance) else None)
    arrays = {
        "dims": dims,
        "dt": [md.dt],
        "A": md.A, "B": md.B, "C": md.C,
        "Qbar": mpc.Qbar,
        "kf_correct": kf.correct_matrix, "kf_predict": kf.predict_matrix,
        "qp_H": mpc._P, "qp_A": mpc._A_gen, "qp_Mz": mpc._Mz, "qp_Mdu": mpc._M2,
        "qp_G": mpc._G2, "qp_PG": mpc._PG, "qp_GPG": mpc._GPG,
        "ho_Ad": ih._Ad, "ho_Bd": ih._Bd, "ho_map": ih._handover,
        "model": [p.a, p.b, p.c, p.d, p.e, p.f],
        "limits": [t.u_min[0], t.u_max[0], t.du_max[0]],
        "swing": [getattr(s, f) for f in SWING_FIELDS],
        "start_mode": [c.supervisor.start_mode],
        "daqp": [DAQP_SETTINGS["primal_tol"], DAQP_SETTINGS["iter_limit"]],
        "gate": c.gate.bounds.as_list(),
        "io_delay": [t.io_delay],
        **({"travel": [mpc.theta_max, mpc._nt]} if mpc._nt else {}),
        **({"move": [t.move_time, *t.move_acc, t.move_rate]} if t.move_time > 0 else {}),
        **law_entries,
        # what the design was made from (the runtime does not read these): for modelDescription and reports
        "tuning_Qy": mpc.Qy, "tuning_R": mpc.R, "tuning_Sy": mpc.Sy, "tuning_Sun": mpc.Sun, "tuning_Si": mpc.Si,
        "tuning_Qk": kf.Qk if kf.Qk.shape == (md.nx, md.nx) else kf.Qk[0, 0] * np.eye(md.nx),
        "tuning_Rk": kf.Rk, "tuning_Qd": kf.Qd,
        "model_params": [getattr(p, f) for f in PARAMETER_FIELDS],
    }
    out = {}
    for name, v in arrays.items():
        a = np.asarray(v, dtype=float)
        out[name] = np.ascontiguousarray(a.reshape(1, -1) if a.ndim < 2 else a)
    return out


def pack(arrays: dict[str, np.ndarray]) -> bytes:
    """The file image of ``arrays`` (see the module docstring)."""
    table, data, offset = [], [], 0
    for name, a in arrays.items():
        key = name.encode("ascii")
        if len(key) >= 20:
            raise ValueError(f"entry name {name!r} is longer than 19 characters")
        a = np.ascontiguousarray(a, dtype="<f8")
        table.append(ENTRY.pack(key, a.shape[0], a.shape[1], offset))
        data.append(a.tobytes())
        offset += a.size
    body = b"".join(table) + b"".join(data)
    return HEADER.pack(MAGIC, VERSION, len(arrays), len(body), zlib.crc32(body), 0) + body


def unpack(blob: bytes) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack`; ``ValueError`` naming what is wrong with a bad image."""
    if len(blob) < HEADER.size:
        raise ValueError(f"truncated: {len(blob)} bytes, shorter than the {HEADER.size}-byte header")
    magic, version, n, body_len, crc, _ = HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise ValueError("not an IHMPC design file (bad magic)")
    if version != VERSION:
        raise ValueError(f"unsupported version {version} (this reader reads {VERSION})")
    body = blob[HEADER.size:]
    if len(body) != body_len:
        raise ValueError(f"truncated: header says {body_len} body bytes, file has {len(body)}")
    if zlib.crc32(body) != crc:
        raise ValueError("checksum mismatch: the file is corrupt")
    data0 = n * ENTRY.size
    out = {}
    for k in range(n):
        name, rows, cols, off = ENTRY.unpack_from(body, k * ENTRY.size)
        start = data0 + 8 * off
        out[name.rstrip(b"\0").decode("ascii")] = np.frombuffer(body, "<f8", rows * cols, start).reshape(rows, cols)
    return out


def write_design(path, controller: PendulumController) -> Path:
    """Write ``controller``'s design data to ``path``; returns the path."""
    path = Path(path)
    path.write_bytes(pack(design_arrays(controller)))
    return path


def read_design(path) -> dict[str, np.ndarray]:
    return unpack(Path(path).read_bytes())
