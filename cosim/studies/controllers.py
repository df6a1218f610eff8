"""The controllers of the domain study, by the name ``--controllers`` takes (no numpy here: the
command line's help lists them)."""

from __future__ import annotations

from typing import NamedTuple

PRESET = "srv02-rotpen"


def _ihmpc(name: str):
    def make(params, du_max: float, u_max: float):
        from ihmpc_fmu.blocks import make_block
        from ihmpc_fmu.tuning import Tuning

        return make_block(name, params, tuning=Tuning.preset(PRESET).replace(du_max=du_max, u_min=-u_max, u_max=u_max))
    return make


def _lqmpc(params, du_max: float, u_max: float):
    from ihmpc_fmu.blocks import make_block

    return make_block("lqmpc", params, du_max=du_max, u_max=u_max)


def _lqr(params, _du_max, u_max: float):
    from ihmpc_fmu.blocks import make_block

    return make_block("lqr", params, v_max=u_max)


class Block(NamedTuple):
    label: str
    make: object  # (params, du_max V, u_max V) -> a controller block in balance mode
    rate_limited: bool  # False: the block has no move limit; it runs once per u limit


#: the controllers of the study, by the name ``--controllers`` takes
BLOCKS = {
    "ihmpc": Block("IHMPC slacked", _ihmpc("ihmpc"), True),
    "ihmpc-hard": Block("IHMPC hard terminal", _ihmpc("ihmpc-hard"), True),
    "lqmpc": Block("LQ-MPC + Kalman", _lqmpc, True),
    "lqr": Block("LQR (stock)", _lqr, False),
}
