"""The Quanser HIL backend against a stand-in ``quanser.hardware`` module (no board here):
channel mapping, counts to radians, watchdog calls, amplifier enable line."""

from __future__ import annotations

import math
import sys
import types

import numpy as np
import pytest

from cosim.bridge.backends import BackendError, EncoderMap, QuanserBackend, open_backend, rig_preset_for
from cosim.errors import UserError


class FakeHILError(Exception):
    def get_error_message(self):
        return "fake HIL error"


class FakeHIL:
    instances: list = []

    def __init__(self, card_type, card_identifier):
        self.card_type, self.card_identifier = card_type, card_identifier
        self.calls = []
        self.counts = {0: 0, 1: 0}
        self.reload_ok = True
        FakeHIL.instances.append(self)

    def _log(self, name, *args):
        self.calls.append((name, *[np.array(a).tolist() if isinstance(a, np.ndarray) else a for a in args]))

    def set_encoder_counts(self, channels, n, buffer):
        self._log("set_encoder_counts", channels, n, buffer)
        for c, v in zip(channels, buffer, strict=True):
            self.counts[int(c)] = int(v)

    def read_encoder(self, channels, n, buffer):
        assert buffer.dtype == np.int32 and channels.dtype == np.uint32
        self._log("read_encoder", channels, n)
        for i, c in enumerate(channels):
            buffer[i] = self.counts[int(c)]

    def write_analog(self, channels, n, buffer):
        assert buffer.dtype == np.float64 and channels.dtype == np.uint32
        self._log("write_analog", channels, n, buffer)

    def write_digital(self, channels, n, buffer):
        self._log("write_digital", channels, n, buffer)

    def watchdog_set_analog_expiration_state(self, channels, n, voltages):
        self._log("watchdog_set_analog_expiration_state", channels, n, voltages)

    def watchdog_set_digital_expiration_state(self, channels, n, states):
        self._log("watchdog_set_digital_expiration_state", channels, n, states)

    def watchdog_start(self, timeout):
        self._log("watchdog_start", timeout)

    def watchdog_reload(self):
        self._log("watchdog_reload")
        return self.reload_ok

    def watchdog_stop(self):
        self._log("watchdog_stop")

    def close(self):
        self._log("close")

    def names(self):
        return [c[0] for c in self.calls]


@pytest.fixture
def fake_quanser(monkeypatch):
    hw = types.ModuleType("quanser.hardware")
    hw.HIL = FakeHIL
    hw.HILError = FakeHILError
    hw.DigitalState = types.SimpleNamespace(LOW=0, HIGH=1, TRISTATE=2, NO_CHANGE=3)
    pkg = types.ModuleType("quanser")
    pkg.hardware = hw
    monkeypatch.setitem(sys.modules, "quanser", pkg)
    monkeypatch.setitem(sys.modules, "quanser.hardware", hw)
    FakeHIL.instances = []
    return hw


def test_q8_usb_srv02_rotpen(fake_quanser):
    b = open_backend("quanser:q8_usb:0", EncoderMap(4096, 4096, 1), watchdog=0.05)
    assert isinstance(b, QuanserBackend) and rig_preset_for("quanser:q8_usb:0") == "srv02-rotpen"
    b.open()
    card = FakeHIL.instances[0]
    assert (card.card_type, card.card_identifier) == ("q8_usb", "0")
    assert card.calls[0] == ("set_encoder_counts", [0, 1], 2, [0, 0])  # zeroed at open: arm centred, hanging
    b.enable()
    assert ("watchdog_set_analog_expiration_state", [0], 1, [0.0]) in card.calls
    assert "watchdog_start" not in card.names()  # started by the first write
    assert "write_digital" not in card.names()  # Q8-USB: no enable line by default
    # counts -> radians: encoder 0 = arm, encoder 1 = pendulum reading 0 hanging down
    card.counts = {0: 1024, 1: 0}
    theta, alpha = b.read()
    assert theta == pytest.approx(math.pi / 2) and alpha == pytest.approx(-math.pi)
    card.counts = {0: -512, 1: 2048}
    theta, alpha = b.read()
    assert theta == pytest.approx(-math.pi / 4) and alpha == pytest.approx(0.0)  # upright
    b.write(3.5)
    assert ("watchdog_start", 0.05) in card.calls
    assert card.calls[-1] == ("write_analog", [0], 1, [3.5])  # analog output 0
    n_reload = card.names().count("watchdog_reload")
    b.read()
    assert card.names().count("watchdog_reload") == n_reload + 1  # reloaded each sample, before reading
    i_reload = len(card.calls) - 1 - card.names()[::-1].index("watchdog_reload")
    assert card.calls[i_reload + 1][0] == "read_encoder"
    # watchdog expired -> a hardware fault
    card.reload_ok = False
    with pytest.raises(BackendError, match="watchdog expired"):
        b.read()
    # stop: 0 V, watchdog stopped, board closed
    report = b.safe_stop()
    assert report.zero_confirmed and report.problems == []
    names = card.names()
    assert ("write_analog", [0], 1, [0.0]) in card.calls[-5:]
    assert names[-2:] == ["watchdog_stop", "close"]


def test_qube_servo2_enable_line_and_sign(fake_quanser):
    assert rig_preset_for("quanser:qube_servo2_usb:0") == "qube-servo2"
    b = open_backend("quanser:qube_servo2_usb:0", EncoderMap(2048, 2048, -1))
    b.open()
    b.enable()
    card = FakeHIL.instances[0]
    assert ("watchdog_set_digital_expiration_state", [0], 1, [0]) in card.calls  # enable line low on expiry
    assert ("write_digital", [0], 1, [1]) in card.calls  # amplifier enabled by digital output 0
    card.counts = {0: 512, 1: -1024}
    theta, alpha = b.read()
    assert theta == pytest.approx(math.pi / 2)
    assert (alpha + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0.0)  # alpha_sign -1: upright
    b.write(1.0)
    b.safe_stop()
    assert ("write_digital", [0], 1, [0]) in card.calls  # disabled at stop
    assert card.names()[-1] == "close"


def test_uri_options(fake_quanser):
    b = open_backend("quanser:q8_usb:1?enable_do=3&reset=0&ao=1&enc_pend=2", EncoderMap())
    assert (b.ident, b.enable_do, b.reset, b.ao, b.enc_pend) == ("1", 3, False, 1, 2)
    b.open()
    assert "set_encoder_counts" not in FakeHIL.instances[0].names()
    with pytest.raises(UserError, match="unknown option"):
        open_backend("quanser:q8_usb:0?colour=red", EncoderMap())
    with pytest.raises(UserError, match="quanser:BOARD:ID"):
        open_backend("quanser:q8_usb", EncoderMap())


def test_missing_quanser_module_explains(monkeypatch):
    monkeypatch.setitem(sys.modules, "quanser", None)
    monkeypatch.setitem(sys.modules, "quanser.hardware", None)
    b = open_backend("quanser:q8_usb:0", EncoderMap())  # imported lazily: creating the backend works
    with pytest.raises(UserError, match="Quanser SDK"):
        b.open()


def test_disable_goes_on_after_a_failed_zero(fake_quanser, monkeypatch):
    """A failing 0 V write at stop does not skip the enable line and the watchdog stop."""
    b = open_backend("quanser:qube_servo2_usb:0", EncoderMap(2048, 2048, -1))
    b.open()
    b.enable()
    b.write(1.0)
    card = FakeHIL.instances[0]
    real = card.write_analog

    def failing_zero(channels, n, buffer):
        if buffer[0] == 0.0:
            raise FakeHILError()
        real(channels, n, buffer)

    monkeypatch.setattr(card, "write_analog", failing_zero)
    report = b.safe_stop()
    assert not report.zero_confirmed and not report.disabled and not report.safe
    assert "fake HIL error" in "; ".join(report.problems)
    tail = card.names()[-3:]
    assert ("write_digital", [0], 1, [0]) in card.calls and tail == ["write_digital", "watchdog_stop", "close"]


@pytest.mark.parametrize("uri, message", [
    ("quanser:foo:0", "unknown Quanser board 'foo'"),
    ("quanser:q8_usb:0?ao=99999999999", "ao='99999999999' is not a channel number (0..255)"),
    ("quanser:q8_usb:0?enc_arm=4294967296", "is not a channel number (0..255)"),
])
def test_boards_and_channels_are_checked(uri, message):
    with pytest.raises(UserError) as e:
        open_backend(uri, EncoderMap())
    assert message in str(e.value)
