"""Hardware backends of the bridge: one small interface (:mod:`.common`), a UDP backend
(:mod:`.udp`) and a Quanser HIL backend (:mod:`.quanser`).

A backend is opened, enabled (amplifier on, rig watchdog started), then each sample ``read()``
returns the two angles (rad: arm ``theta``, pendulum ``alpha`` with 0 upright) and ``write(V)``
sets the motor voltage.  ``disable()`` writes 0 V and turns the amplifier off; ``close()``
releases the hardware.  ``safe_stop()`` does both and never raises: it runs on every exit path.

URIs: ``udp://HOST:PORT`` (see :mod:`cosim.bridge.protocol`) and
``quanser:BOARD:ID[?key=value&...]`` (e.g. ``quanser:q8_usb:0``, ``quanser:qube_servo2_usb:0``).
"""

from __future__ import annotations

from ...errors import UserError
from .. import protocol as P
from .common import (
    Backend,
    BackendError,
    BackendRefusal,
    BackendRefused,
    BackendTimeout,
    BackendWatchdog,
    BackendWrongSource,
    EncoderMap,
    StopReport,
)
from .quanser import QUANSER_BOARDS, QuanserBackend, quanser_backend, rig_preset_for
from .udp import UDPBackend

__all__ = ["QUANSER_BOARDS", "Backend", "BackendError", "BackendRefusal", "BackendRefused", "BackendTimeout",
           "BackendWatchdog", "BackendWrongSource", "EncoderMap", "QuanserBackend", "StopReport", "UDPBackend",
           "open_backend", "rig_preset_for"]


def open_backend(uri: str, encoder: EncoderMap, *, timeout: float = 0.02, watchdog: float = 0.05) -> Backend:
    """A (not yet opened) backend for ``uri``."""
    if uri.startswith("udp://"):
        try:
            host, port = P.parse_udp_uri(uri)
        except ValueError as e:
            raise UserError(str(e)) from None
        if port == 0:
            raise UserError(f"{uri}: give the rig's port (udp://HOST:PORT)")
        return UDPBackend(host, port, encoder, timeout=timeout, watchdog=watchdog)
    if uri.startswith("quanser:"):
        return quanser_backend(uri, encoder, watchdog)
    raise UserError(f"unknown hardware {uri!r}: use udp://HOST:PORT or quanser:BOARD:ID")
