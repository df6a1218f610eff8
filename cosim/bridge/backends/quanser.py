"""The Quanser HIL backend: a Quanser data-acquisition board through ``quanser.hardware.HIL``
(imported lazily), and its URIs ``quanser:BOARD:ID[?key=value&...]``."""

from __future__ import annotations

from urllib.parse import parse_qsl

import numpy as np

from ...errors import UserError
from .. import bounds
from .common import Backend, BackendError, EncoderMap

QUANSER_HELP = ("the Quanser HIL Python API (module quanser.hardware) is not installed. It is not on the public "
                "package index: install the Quanser SDK (or QUARC) from Quanser, then its Python wheels "
                "(quanser_api), e.g. `pip install --find-links <SDK>/python quanser-api`")

# board type -> channel map and rig preset (analog out 0 = motor voltage, encoder 0 = arm, 1 = pendulum)
QUANSER_BOARDS = {
    "q8_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    "q2_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    "qpid_e": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": None, "rig": "srv02-rotpen"},
    # QUBE-Servo 2: built-in amplifier, enabled by digital output 0
    "qube_servo2_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": 0, "rig": "qube-servo2"},
    "qube_servo3_usb": {"ao": 0, "enc_arm": 0, "enc_pend": 1, "enable_do": 0, "rig": "qube-servo2"},
}


MAX_CHANNEL = 255  # HIL channel numbers the bridge accepts


def import_hil():
    try:
        from quanser.hardware import HIL, DigitalState, HILError
    except ImportError:
        raise UserError(QUANSER_HELP) from None
    return HIL, HILError, DigitalState


class QuanserBackend(Backend):
    """A Quanser data-acquisition board through ``quanser.hardware.HIL`` (imported lazily).

    At ``open`` the encoder counts are reset to 0 (``reset=0`` in the URI keeps them): start with
    the arm centred and the pendulum hanging at rest.  ``enable`` sets the board's watchdog
    expiration states (analog out 0 V, the enable line low) and enables the amplifier; the first
    ``write`` starts the watchdog (``watchdog`` s) and every ``read`` reloads it first, so a loop that
    stops for longer leaves the board at 0 V on its own.  Untested on a real board.
    """

    has_watchdog = True

    def __init__(self, board: str, ident: str, encoder: EncoderMap, watchdog: float = 0.05, ao: int = 0,
                 enc_arm: int = 0, enc_pend: int = 1, enable_do: int | None = None, reset: bool = True):
        self.board, self.ident, self.enc = board, ident, encoder
        self.watchdog = bounds.check("--watchdog", watchdog)
        self.ao, self.enc_arm, self.enc_pend, self.enable_do, self.reset = ao, enc_arm, enc_pend, enable_do, reset
        self.uri = f"quanser:{board}:{ident}"
        self.card = None
        self.enabled = False
        self._wd_running = False
        self._wd_pending = False
        self.counts = (0, 0)

    @staticmethod
    def _hil_message(e) -> str:
        return e.get_error_message() if hasattr(e, "get_error_message") else str(e)

    def _hil_error(self, what: str, e) -> BackendError:
        return BackendError(f"{self.uri}: {what}: {self._hil_message(e)}")

    def open(self) -> None:
        HIL, HILError, self._DigitalState = import_hil()
        self._HILError = HILError
        self._enc_ch = np.array([self.enc_arm, self.enc_pend], dtype=np.uint32)
        self._enc_buf = np.zeros(2, dtype=np.int32)
        self._ao_ch = np.array([self.ao], dtype=np.uint32)
        self._ao_buf = np.zeros(1, dtype=np.float64)
        self._do_ch = np.array([self.enable_do if self.enable_do is not None else 0], dtype=np.uint32)
        try:
            self.card = HIL(self.board, self.ident)
            if self.reset:
                self.card.set_encoder_counts(self._enc_ch, 2, np.zeros(2, dtype=np.int32))
            self.card.write_analog(self._ao_ch, 1, self._ao_buf)
        except HILError as e:
            raise self._hil_error("open", e) from None

    def _enable_line(self, on: bool) -> None:
        if self.enable_do is not None:
            self.card.write_digital(self._do_ch, 1, np.array([1 if on else 0], dtype=np.int8))

    def enable(self, should_stop=None) -> None:
        try:
            self.card.watchdog_set_analog_expiration_state(self._ao_ch, 1, np.zeros(1, dtype=np.float64))
            if self.enable_do is not None:
                self.card.watchdog_set_digital_expiration_state(
                    self._do_ch, 1, np.array([self._DigitalState.LOW], dtype=np.int32))
            self._enable_line(True)
        except self._HILError as e:
            raise self._hil_error("enable", e) from None
        self._wd_pending = True  # started by the first write: loading the controller may take longer
        self.enabled = self.ever_enabled = True

    def _start_watchdog(self) -> None:
        self._wd_pending = False
        try:
            self.card.watchdog_start(self.watchdog)
            self._wd_running = True
        except self._HILError as e:
            raise self._hil_error("watchdog_start", e) from None

    def read(self) -> tuple[float, float]:
        card = self.card
        try:
            if self._wd_running and not card.watchdog_reload():
                raise BackendError(f"{self.uri}: the board's watchdog expired (outputs at 0 V)")
            card.read_encoder(self._enc_ch, 2, self._enc_buf)
        except self._HILError as e:
            raise self._hil_error("read", e) from None
        c0, c1 = int(self._enc_buf[0]), int(self._enc_buf[1])
        self.counts = (c0, c1)
        return self.enc.angles(c0, c1)

    def write(self, volts: float) -> None:
        if self.card is None:
            return
        if self._wd_pending:
            self._start_watchdog()
        self._ao_buf[0] = volts
        try:
            self.card.write_analog(self._ao_ch, 1, self._ao_buf)
        except self._HILError as e:
            raise self._hil_error("write", e) from None

    def disable(self) -> None:
        """0 V, the enable line low, the watchdog stopped: each attempted even if another fails."""
        if self.card is None:
            return
        errors = []
        self._ao_buf[0] = 0.0
        steps = [("write 0 V", lambda: self.card.write_analog(self._ao_ch, 1, self._ao_buf)),
                 ("enable line low", lambda: self._enable_line(False))]
        if self._wd_running:
            steps.append(("watchdog_stop", self.card.watchdog_stop))
        for what, fn in steps:
            try:
                fn()
            except self._HILError as e:
                errors.append(f"{what}: {self._hil_message(e)}")
        self._wd_running = False
        self.enabled = False
        if errors:
            raise BackendError(f"{self.uri}: disable: " + "; ".join(errors))

    def close(self) -> None:
        if self.card is not None:
            try:
                self.card.close()
            except self._HILError as e:
                raise self._hil_error("close", e) from None
            finally:
                self.card = None


def _bool(text: str, key: str, uri: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise UserError(f"{uri}: {key}={text!r} is not a boolean (1/0)")


def rig_preset_for(uri: str) -> str:
    """The rig preset a hardware URI implies (``qube-servo2`` for QUBE boards)."""
    if uri.startswith("quanser:"):
        parts = uri.split("?", 1)[0].split(":")
        if len(parts) >= 2 and parts[1] in QUANSER_BOARDS:
            return QUANSER_BOARDS[parts[1]]["rig"]
    return "srv02-rotpen"


def quanser_backend(uri: str, encoder: EncoderMap, watchdog: float = 0.05) -> QuanserBackend:
    """A (not yet opened) backend for ``quanser:BOARD:ID[?key=value&...]``."""
    base, _, query = uri.partition("?")
    parts = base.split(":")
    if len(parts) != 3 or not parts[1] or not parts[2]:
        raise UserError(f"{uri}: expected quanser:BOARD:ID (e.g. quanser:q8_usb:0, quanser:qube_servo2_usb:0)")
    board, ident = parts[1], parts[2]
    if board not in QUANSER_BOARDS:
        raise UserError(f"{uri}: unknown Quanser board {board!r} (known: {', '.join(QUANSER_BOARDS)}); its "
                        "channel map and rig are not known to the bridge")
    cfg = dict(QUANSER_BOARDS[board])
    cfg.pop("rig")
    reset = True
    for key, value in parse_qsl(query, keep_blank_values=True):
        if key in ("ao", "enc_arm", "enc_pend"):
            try:
                cfg[key] = int(value)
            except ValueError:
                raise UserError(f"{uri}: {key}={value!r} is not a channel number") from None
            if not 0 <= cfg[key] <= MAX_CHANNEL:
                raise UserError(f"{uri}: {key}={value!r} is not a channel number (0..{MAX_CHANNEL})")
        elif key == "enable_do":
            if value.lower() in ("", "none", "-1"):
                cfg[key] = None
            else:
                try:
                    cfg[key] = int(value)
                    if not 0 <= cfg[key] <= MAX_CHANNEL:
                        raise ValueError
                except ValueError:
                    raise UserError(f"{uri}: enable_do={value!r} is not a digital channel number "
                                    f"(0..{MAX_CHANNEL}, or none)") from None
        elif key == "reset":
            reset = _bool(value, key, uri)
        elif key == "watchdog":
            try:
                watchdog = float(value)
            except ValueError:
                raise UserError(f"{uri}: watchdog={value!r} is not a number of seconds") from None
            bounds.check(f"{uri}: watchdog", watchdog, "watchdog")
        else:
            raise UserError(f"{uri}: unknown option {key!r} (ao, enc_arm, enc_pend, enable_do, reset, watchdog)")
    return QuanserBackend(board, ident, encoder, watchdog=watchdog, reset=reset, **cfg)
