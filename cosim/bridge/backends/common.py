"""What every backend shares: the interface, its errors, the stop report, counts <-> angles."""

from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


class BackendError(RuntimeError):
    """The rig failed (no answer, watchdog expired, I/O error); the message says why in one line."""


class BackendTimeout(BackendError):
    pass


class BackendRefused(BackendError):
    """Nothing listens at the rig's address any more (the kernel says connection refused)."""


class BackendRefusal(BackendError):
    """The rig refused the request (a STATE flagged busy, bad request, used session or wrong source)."""


class BackendWrongSource(BackendRefusal):
    """The rig refused the bridge's datagrams: its session is bound to another source address."""


class BackendWatchdog(BackendError):
    """The rig's watchdog expired: it cut the voltage because no valid command arrived in time."""


@dataclass
class StopReport:
    """What :meth:`Backend.safe_stop` achieved.  ``zero_confirmed``: the rig itself reported 0 V
    applied (UDP: the voltage in its reply) or the call that sets the output succeeded (HIL);
    ``disabled``: the amplifier off, confirmed the same way; ``enabled``: the rig had been enabled
    at all (a bridge that never got the rig has nothing to stop)."""

    zero_confirmed: bool
    problems: list[str]
    watchdog: float = 0.0  # s, the rig-side watchdog that sets 0 V if nothing else did
    disabled: bool = False
    enabled: bool = True

    @property
    def safe(self) -> bool:
        return not self.enabled or (self.zero_confirmed and self.disabled)

    def describe(self) -> str:
        if not self.enabled:
            return "the rig was never enabled"
        if self.zero_confirmed:
            zero = "0 V confirmed by the rig"
        else:
            why = "; ".join(self.problems) or "no confirmation"
            wd = f"; the rig's watchdog sets 0 V within {self.watchdog * 1e3:.0f} ms" if self.watchdog else ""
            zero = f"0 V sent but NOT confirmed ({why}){wd}"
        return zero + (", amplifier disabled" if self.disabled else ", amplifier disable NOT confirmed")


@dataclass(frozen=True)
class EncoderMap:
    """Counts <-> angles.  Arm: ``theta = theta_sign * counts0 * 2 pi / N0``.  Pendulum (reads 0
    hanging down): ``alpha = alpha_sign * counts1 * 2 pi / N1 - pi`` (0 upright, modulo 2 pi)."""

    counts_theta: int = 4096
    counts_alpha: int = 4096
    alpha_sign: int = 1
    theta_sign: int = 1

    def angles(self, c0: int, c1: int) -> tuple[float, float]:
        return (self.theta_sign * c0 * TWO_PI / self.counts_theta,
                self.alpha_sign * c1 * TWO_PI / self.counts_alpha - math.pi)

    def counts(self, theta: float, alpha: float) -> tuple[int, int]:
        """The inverse (used by the emulator): ``alpha`` as in Eq. 1 (pi = hanging)."""
        c0 = round(self.theta_sign * theta * self.counts_theta / TWO_PI)
        c1 = round(self.alpha_sign * (alpha - math.pi) * self.counts_alpha / TWO_PI)
        return int(c0), int(c1)

    @classmethod
    def from_rig(cls, rig) -> EncoderMap:
        return cls(int(rig.encoder_theta) or 4096, int(rig.encoder_alpha) or 4096, int(rig.alpha_sign))


class Backend:
    """The interface.  ``counts`` holds the raw encoder counts of the last read."""

    uri: str = ""
    has_watchdog: bool = False
    watchdog: float = 0.0
    counts: tuple[int, int] = (0, 0)
    ever_enabled: bool = False  # set by enable(): whether stopping has anything to stop

    def open(self) -> None:
        raise NotImplementedError

    def enable(self, should_stop=None) -> None:
        raise NotImplementedError

    def read(self) -> tuple[float, float]:
        raise NotImplementedError

    def write(self, volts: float) -> None:
        raise NotImplementedError

    def disable(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def safe_stop(self) -> StopReport:
        """0 V and amplifier off, each confirmed where the rig can say so, then close; never raises."""
        problems: list[str] = []
        was_enabled = self.ever_enabled
        zero = disabled = False
        try:
            self.write(0.0)
            zero = True
        except Exception as e:  # noqa: BLE001 - every exit path must get through this
            problems.append(f"write 0 V: {e}")
        try:
            self.disable()
            disabled = True
        except Exception as e:  # noqa: BLE001
            problems.append(f"disable: {e}")
        try:
            self.close()
        except Exception as e:  # noqa: BLE001
            problems.append(f"close: {e}")
        return StopReport(zero, problems, self.watchdog if self.has_watchdog else 0.0, disabled, was_enabled)
