"""SMC with state observer (smc-sob) and with state + disturbance observers (smc-sdob).

docs/model.md 3.2, on the estimated states (k_u at the nominal P_L = 0; under load the flow-gain
error is part of what the DOB, or for smc-sob the robust term, absorbs):

    e_i = x_id - x_i^,   s = e3 + c2 e2 + c1 e1
    u = ( c3 s + x3d' + c2 e3 + c1 e2 + f(x^) - d^ + beta * switch(s) ) / k_u

switch(s): `sign` (the paper), `sat` (s / phi, boundary layer) or `implicit` (backward Euler).
With `surface: hydraulic` (c1 = a2, c2 = a3 of the nominal model) s is, up to the observer's
innovation a2 (y - x1^), the error of the canonical state xi3 = x3 + a3 x2 + a2 x1 ~ a2 x1: the
surface leaves the lightly damped hydraulic mode (~450 Hz, just below the 500 Hz Nyquist limit
of a 1 kHz loop) where it is and closes a position loop of bandwidth ~ c3 + beta/phi. The noisy
estimates x2^, x3^ then cancel out of u. A surface that places those poles itself (cancelling
the hydraulic mode) is not realisable at 1 kHz: see `rtctl tune`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

from rtctl.controllers.base import Controller
from rtctl.controllers.dob import ChenDOB
from rtctl.controllers.model import third_order_model
from rtctl.controllers.observers import ObserverGains, SlidingModeObserver, warn_gains
from rtctl.core.params import HydraulicParams
from rtctl.reference import RefSample
from rtctl.core.schema import Reader
from rtctl.core.units import MS

__all__ = ["SWITCHING", "Switching", "SmcConfig", "SmcSOb", "SmcSDOb", "parse_smc_gains",
           "parse_smc_config", "make_smc", "SMC_NAMES"]


class Switching(StrEnum):
    """The switching function of the reaching law (config key `switching`)."""

    SIGN = "sign"            # sgn(s), the paper's
    SAT = "sat"              # s / phi clipped to [-1, 1]: a boundary layer of width phi
    IMPLICIT = "implicit"    # backward-Euler Sgn(s) (Acary & Brogliato 2010)


SWITCHING = tuple(law.value for law in Switching)
SMC_NAMES = ("smc-sob", "smc-sdob")


@dataclass(frozen=True, slots=True)
class SmcConfig:
    """Gains of one SMC controller (SI). c1, c2 = None means `surface: hydraulic`."""

    c1_1_s2: float | None
    c2_1_s: float | None
    c3_1_s: float
    beta_m_s3: float
    switching: str
    boundary_layer_m_s2: float
    observer: ObserverGains
    dob_bandwidth_rad_s: float | None      # None for smc-sob
    bumpless_tau_s: float


def parse_smc_gains(name: str, r: Reader) -> SmcConfig:
    """Validate one `controllers.<name>` section (SI keys carrying their units)."""
    if name not in SMC_NAMES:
        raise r.error(None, f"unknown SMC controller {name!r}; expected one of {SMC_NAMES}")
    surface = r.string("surface", "hydraulic", choices=("hydraulic", "explicit"))
    if surface == "hydraulic":
        for key in ("c1_1_s2", "c2_1_s"):
            if r.has(key):
                raise r.error(key, "surface: hydraulic takes c1, c2 from the model; "
                                   "use surface: explicit to set them")
        c1 = c2 = None
    else:
        c1 = r.number("c1_1_s2", gt=0.0)
        c2 = r.number("c2_1_s", gt=0.0)
    c3 = r.number("c3_1_s", gt=0.0)
    beta = r.number("beta_m_s3", ge=0.0)
    switching = r.string("switching", "sat", choices=SWITCHING)
    phi = r.number("boundary_layer_m_s2", 1.0, gt=0.0)
    tau_b = r.number("bumpless_tau_ms", 20.0, gt=0.0) * MS
    observer = ObserverGains.from_reader(r.section("observer", required=True))
    dob_bw = None
    if name == "smc-sdob":
        dob_r = r.section("dob", required=True)
        dob_bw = dob_r.number("bandwidth_rad_s", gt=0.0)
        dob_r.done()
    r.done()
    return SmcConfig(c1_1_s2=c1, c2_1_s=c2, c3_1_s=c3, beta_m_s3=beta, switching=switching,
                     boundary_layer_m_s2=phi, observer=observer, dob_bandwidth_rad_s=dob_bw,
                     bumpless_tau_s=tau_b)


def parse_smc_config(name: str, cfg: Mapping[str, Any], source: str = "<config>") -> SmcConfig:
    """`parse_smc_gains` on a plain mapping; ConfigError names the key."""
    return parse_smc_gains(name, Reader(source, cfg, f"controllers.{name}"))


class SmcSOb(Controller):
    """SMC with the sliding-mode state observer; d^ = 0 (paper Eq. 27 without the DOB)."""

    name: ClassVar[str] = "smc-sob"
    term_names: ClassVar[tuple[str, ...]] = (
        "smc_s_m_s2", "x1_hat_m", "x2_hat_m_s", "x3_hat_m_s2", "d_hat_m_s3", "u_switch_a",
        "u_bumpless_a")

    def __init__(self, nominal: HydraulicParams, cfg: SmcConfig,
                 dt_s: float, current_limit_a: float) -> None:
        model = third_order_model(nominal)
        if not dt_s > 0.0 or not current_limit_a > 0.0:
            raise ValueError("dt_s and current_limit_a must be > 0")
        self.model = model
        self.cfg = cfg
        self.dt_s = dt_s
        self.limit = current_limit_a
        self.c1 = model.a2 if cfg.c1_1_s2 is None else cfg.c1_1_s2
        self.c2 = model.a3 if cfg.c2_1_s is None else cfg.c2_1_s
        self.c3 = cfg.c3_1_s
        self.beta = cfg.beta_m_s3
        self.inv_phi = 1.0 / cfg.boundary_layer_m_s2
        self.switching = Switching(cfg.switching)
        self._reaching = {Switching.SIGN: self._reach_sign, Switching.SAT: self._reach_sat,
                          Switching.IMPLICIT: self._reach_implicit}[self.switching]
        self.inv_ku = 1.0 / model.k_u
        # The valve's spool is centred at -bias: the law computes the current the valve must
        # see (which the observer's model takes as its input), the command is that minus the
        # nominal bias.
        self.bias = nominal.valve_null_bias_a
        if not (math.isfinite(self.bias) and abs(self.bias) < current_limit_a):
            raise ValueError("the model's valve null bias must be finite and inside the current limit")
        warn_gains(cfg.observer, self.name)
        self.obs = SlidingModeObserver(model, cfg.observer, self._make_dob(),
                                       nominal.spool_time_constant_s)
        self.s = 0.0
        self.u_sw = 0.0
        self.u_off = 0.0     # bumpless offset applied in the last update, A
        self._off = 0.0      # offset for the next update

    def _make_dob(self) -> ChenDOB | None:
        return None

    def _law(self, ref: RefSample, h: float) -> float:
        """Control current in A from the observer's current estimates (no limits, no offset)."""
        o = self.obs
        c1 = self.c1
        c2 = self.c2
        e1 = ref.x_m - o.x1
        e2 = ref.v_m_s - o.x2
        e3 = ref.a_m_s2 - o.x3
        s = e3 + c2 * e2 + c1 * e1
        m = self.model
        f = m.a1 * o.x1 + m.a2 * o.x2 + m.a3 * o.x3
        beta = self.beta
        sw, reach = self._reaching(s, h)
        self.s = s
        self.u_sw = beta * sw * self.inv_ku
        # The paper's Eq. 14/27 add +d^; with d entering x3' with + (docs/model.md 2) it is subtracted.
        return (reach + ref.j_m_s3 + c2 * e3 + c1 * e2 + f - o.d_hat) * self.inv_ku

    # The reaching laws, one per `Switching`: (switching term, c3 s + beta sw or its implicit form).

    def _reach_sign(self, s: float, h: float) -> tuple[float, float]:
        sw = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        return sw, self.c3 * s + self.beta * sw

    def _reach_sat(self, s: float, h: float) -> tuple[float, float]:
        sw = s * self.inv_phi
        if sw > 1.0:
            sw = 1.0
        elif sw < -1.0:
            sw = -1.0
        return sw, self.c3 * s + self.beta * sw

    def _reach_implicit(self, s: float, h: float) -> tuple[float, float]:
        # Implicit (backward-Euler) reaching law s' = -c3 s - beta Sgn(s) (Acary & Brogliato 2010).
        c3, beta = self.c3, self.beta
        hb = h * beta
        if hb > 0.0:
            sw = s / hb
            if sw > 1.0:
                sw = 1.0
            elif sw < -1.0:
                sw = -1.0
        else:
            sw = 0.0
        return sw, c3 * (s - hb * sw) / (1.0 + h * c3) + beta * sw

    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        u_a += self.bias     # as the valve sees it
        self.obs.reset(y_m, ref.v_m_s, ref.a_m_s2, 0.0, u_a)
        u0 = self._law(ref, self.dt_s)
        self._bumpless(u0, u_a)

    def _bumpless(self, u0: float, u_a: float) -> None:
        # No DOB to seed: a decaying offset makes the first output equal u_a.
        self._off = u_a - u0

    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        self.obs.step(y_m, u_last_a + self.bias, dt_s)
        u = self._law(ref, dt_s)
        off = self._off
        self.u_off = off
        if off != 0.0:
            u += off
            off *= math.exp(-dt_s / self.cfg.bumpless_tau_s)
            self._off = off if abs(off) > 1e-12 else 0.0
        u -= self.bias
        lim = self.limit
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        return u

    def terms(self) -> tuple[float, ...]:
        o = self.obs
        return (self.s, o.x1, o.x2, o.x3, o.d_hat, self.u_sw, self.u_off)

    def innovation_m(self) -> float | None:
        o = self.obs
        return o.y_prev - o.x1   # the sample the observer last took minus its estimate


class SmcSDOb(SmcSOb):
    """SMC with the state observer and Chen's disturbance observer coupled to it."""

    name: ClassVar[str] = "smc-sdob"

    def _make_dob(self) -> ChenDOB | None:
        assert self.cfg.dob_bandwidth_rad_s is not None
        return ChenDOB(self.cfg.dob_bandwidth_rad_s)

    def _bumpless(self, u0: float, u_a: float) -> None:
        # Seed d^ so that the first output equals u_a, but only within the observer's margin
        # mu3 - C_h: a larger d - d^ than mu3 can absorb would drive the coupled pair off its
        # sliding mode. The rest of the mismatch goes to the decaying offset, as for smc-sob.
        g = self.cfg.observer
        margin = max(g.mu3 - g.disturbance_bound_m_s3, 0.0)
        d0 = (u0 - u_a) * self.model.k_u
        if d0 > margin:
            d0 = margin
        elif d0 < -margin:
            d0 = -margin
        self.obs.set_d_hat(d0)
        self._off = u_a - (u0 - d0 * self.inv_ku)


def make_smc(name: str, nominal: HydraulicParams, cfg: Mapping[str, Any] | SmcConfig,
             dt_s: float, current_limit_a: float) -> Controller:
    """Build `smc-sob` or `smc-sdob` from its config section (a plain mapping or parsed)."""
    parsed = cfg if isinstance(cfg, SmcConfig) else parse_smc_config(name, cfg)
    if name == "smc-sob":
        if parsed.dob_bandwidth_rad_s is not None:
            raise ValueError("smc-sob: has no disturbance observer (dob)")
        return SmcSOb(nominal, parsed, dt_s, current_limit_a)
    if name == "smc-sdob":
        if parsed.dob_bandwidth_rad_s is None:
            raise ValueError("smc-sdob: dob.bandwidth_rad_s is required")
        return SmcSDOb(nominal, parsed, dt_s, current_limit_a)
    raise ValueError(f"unknown SMC controller {name!r}; expected one of {SMC_NAMES}")
