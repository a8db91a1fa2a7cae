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
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rtctl.controllers.base import Controller
from rtctl.controllers.dob import ChenDOB
from rtctl.controllers.model import third_order_model
from rtctl.core.jit import ArrayField, kernel
from rtctl.controllers.observer_gains import ObserverGains, warn_gains
from rtctl.controllers.observers import (OBS_D_HAT, OBS_HAS_DOB, OBS_X1, OBS_X2, OBS_X3, OBS_Y_PREV,
                                         SlidingModeObserver, obs_reset, obs_set_d_hat, obs_step)
from rtctl.core.params import HydraulicParams
from rtctl.reference import RefSample
from rtctl.core.schema import Reader
from rtctl.core.units import MS

__all__ = ["SWITCHING", "Switching", "SmcConfig", "SmcSOb", "SmcSDOb", "parse_smc_gains",
           "make_smc", "SMC_NAMES", "smc_law", "smc_reset", "smc_update"]

Array = npt.NDArray[np.float64]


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


# The SMC's state array (`SmcSOb.state`): s (m/s^2), the switching term's current and the
# bumpless offset applied in the last update (A), the offset for the next update (A).
SMC_S, SMC_U_SW, SMC_U_OFF, SMC_OFF = range(4)
SMC_STATE_SIZE = 4
# Its coefficient array (`SmcSOb.coeffs`): the surface, c3, beta, 1/phi, the model (a1..a3,
# k_u, 1/k_u), the valve's null bias (A), the current limit (A), the nominal period and the
# bumpless offset's time constant (s), the margin mu3 - C_h that d^ may be seeded within
# (m/s^3) and the switching function (SMC_SIGN, SMC_SAT, SMC_IMPLICIT).
(SMC_C1, SMC_C2, SMC_C3, SMC_BETA, SMC_INV_PHI, SMC_A1, SMC_A2, SMC_A3, SMC_K_U, SMC_INV_KU,
 SMC_BIAS, SMC_LIMIT, SMC_DT, SMC_BUMPLESS_TAU, SMC_SEED_MARGIN, SMC_SWITCHING) = range(16)
SMC_COEFF_SIZE = 16
SMC_SIGN, SMC_SAT, SMC_IMPLICIT = 0.0, 1.0, 2.0
_SWITCHING_CODE = {Switching.SIGN: SMC_SIGN, Switching.SAT: SMC_SAT,
                   Switching.IMPLICIT: SMC_IMPLICIT}


@kernel
def smc_law(st: Array, co: Array, ost: Array, x_d: float, v_d: float, a_d: float, j_d: float,
            h: float) -> float:
    """Control current in A from the observer's estimates (`ost`) for the reference x_d and its
    derivatives (no limits, no offset); stores s and the switching term's current."""
    x1 = ost[OBS_X1]
    x2 = ost[OBS_X2]
    x3 = ost[OBS_X3]
    c1 = co[SMC_C1]
    c2 = co[SMC_C2]
    c3 = co[SMC_C3]
    beta = co[SMC_BETA]
    e1 = x_d - x1
    e2 = v_d - x2
    e3 = a_d - x3
    s = e3 + c2 * e2 + c1 * e1
    f = co[SMC_A1] * x1 + co[SMC_A2] * x2 + co[SMC_A3] * x3
    law = co[SMC_SWITCHING]
    # The reaching law: switching term sw and c3 s + beta sw, or its implicit form.
    if law == SMC_SIGN:
        sw = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        reach = c3 * s + beta * sw
    elif law == SMC_SAT:
        sw = s * co[SMC_INV_PHI]
        if sw > 1.0:
            sw = 1.0
        elif sw < -1.0:
            sw = -1.0
        reach = c3 * s + beta * sw
    else:
        # Implicit (backward-Euler) reaching law s' = -c3 s - beta Sgn(s) (Acary & Brogliato 2010).
        hb = h * beta
        if hb > 0.0:
            sw = s / hb
            if sw > 1.0:
                sw = 1.0
            elif sw < -1.0:
                sw = -1.0
        else:
            sw = 0.0
        reach = c3 * (s - hb * sw) / (1.0 + h * c3) + beta * sw
    inv_ku = co[SMC_INV_KU]
    st[SMC_S] = s
    st[SMC_U_SW] = beta * sw * inv_ku
    # The paper's Eq. 14/27 add +d^; with d entering x3' with + (docs/model.md 2) it is subtracted.
    return (reach + j_d + c2 * e3 + c1 * e2 + f - ost[OBS_D_HAT]) * inv_ku


@kernel
def smc_reset(st: Array, co: Array, ost: Array, oco: Array, dst: Array, dco: Array,
              x_d: float, v_d: float, a_d: float, j_d: float, y_m: float, u_a: float) -> None:
    """Bumpless start (see `SmcSOb.reset`): the observer seeded at y, then d^ (with a DOB,
    within the observer's margin) and the decaying offset chosen so that the first output
    is `u_a`."""
    u_a += co[SMC_BIAS]     # as the valve sees it
    obs_reset(ost, oco, dst, dco, y_m, v_d, a_d, 0.0, u_a)
    u0 = smc_law(st, co, ost, x_d, v_d, a_d, j_d, co[SMC_DT])
    if oco[OBS_HAS_DOB] != 0.0:
        # Seed d^ so that the first output equals u_a, but only within the observer's margin
        # mu3 - C_h: a larger d - d^ than mu3 can absorb would drive the coupled pair off its
        # sliding mode. The rest of the mismatch goes to the decaying offset, as for smc-sob.
        margin = co[SMC_SEED_MARGIN]
        d0 = (u0 - u_a) * co[SMC_K_U]
        if d0 > margin:
            d0 = margin
        elif d0 < -margin:
            d0 = -margin
        obs_set_d_hat(ost, oco, dst, dco, d0)
        st[SMC_OFF] = u_a - (u0 - d0 * co[SMC_INV_KU])
    else:
        # No DOB to seed: a decaying offset makes the first output equal u_a.
        st[SMC_OFF] = u_a - u0


@kernel
def smc_update(st: Array, co: Array, ost: Array, oco: Array, dst: Array, dco: Array,
               x_d: float, v_d: float, a_d: float, j_d: float, y_m: float, u_last_a: float,
               dt_s: float) -> float:
    """One cycle: the observer's step, the law, the bumpless offset, the bias, the limit."""
    bias = co[SMC_BIAS]
    obs_step(ost, oco, dst, dco, y_m, u_last_a + bias, dt_s)
    u = smc_law(st, co, ost, x_d, v_d, a_d, j_d, dt_s)
    off = st[SMC_OFF]
    st[SMC_U_OFF] = off
    if off != 0.0:
        u += off
        off *= math.exp(-dt_s / co[SMC_BUMPLESS_TAU])
        st[SMC_OFF] = off if abs(off) > 1e-12 else 0.0
    u -= bias
    lim = co[SMC_LIMIT]
    if u > lim:
        u = lim
    elif u < -lim:
        u = -lim
    return u


class SmcSOb(Controller):
    """SMC with the sliding-mode state observer; d^ = 0 (paper Eq. 27 without the DOB).

    `state` and `coeffs` are the kernels' arrays (layout: the SMC_* indices); the observer
    (`obs`) and its DOB hold theirs.
    """

    name: ClassVar[str] = "smc-sob"
    term_names: ClassVar[tuple[str, ...]] = (
        "smc_s_m_s2", "x1_hat_m", "x2_hat_m_s", "x3_hat_m_s2", "d_hat_m_s3", "u_switch_a",
        "u_bumpless_a")

    c1 = ArrayField("coeffs", SMC_C1, "1/s^2")
    c2 = ArrayField("coeffs", SMC_C2, "1/s")
    c3 = ArrayField("coeffs", SMC_C3, "1/s")
    beta = ArrayField("coeffs", SMC_BETA, "m/s^3")
    inv_phi = ArrayField("coeffs", SMC_INV_PHI, "1 / boundary layer, s^2/m")
    inv_ku = ArrayField("coeffs", SMC_INV_KU, "A per m/s^3")
    bias = ArrayField("coeffs", SMC_BIAS, "the model's valve null bias, A")
    limit = ArrayField("coeffs", SMC_LIMIT, "current limit, A")
    dt_s = ArrayField("coeffs", SMC_DT, "nominal period, s")
    s = ArrayField("state", SMC_S, "sliding variable after the last update, m/s^2")
    u_sw = ArrayField("state", SMC_U_SW, "the switching term's current, A")
    u_off = ArrayField("state", SMC_U_OFF, "bumpless offset applied in the last update, A")

    def __init__(self, nominal: HydraulicParams, cfg: SmcConfig,
                 dt_s: float, current_limit_a: float) -> None:
        model = third_order_model(nominal)
        if not dt_s > 0.0 or not current_limit_a > 0.0:
            raise ValueError("dt_s and current_limit_a must be > 0")
        self.model = model
        self.cfg = cfg
        self.switching = Switching(cfg.switching)
        # The valve's spool is centred at -bias: the law computes the current the valve must
        # see (which the observer's model takes as its input), the command is that minus the
        # nominal bias.
        bias = nominal.valve_null_bias_a
        if not (math.isfinite(bias) and abs(bias) < current_limit_a):
            raise ValueError("the model's valve null bias must be finite and inside the current limit")
        co = np.zeros(SMC_COEFF_SIZE)
        co[SMC_C1] = model.a2 if cfg.c1_1_s2 is None else cfg.c1_1_s2
        co[SMC_C2] = model.a3 if cfg.c2_1_s is None else cfg.c2_1_s
        co[SMC_C3] = cfg.c3_1_s
        co[SMC_BETA] = cfg.beta_m_s3
        co[SMC_INV_PHI] = 1.0 / cfg.boundary_layer_m_s2
        co[SMC_A1], co[SMC_A2], co[SMC_A3], co[SMC_K_U] = model.a1, model.a2, model.a3, model.k_u
        co[SMC_INV_KU] = 1.0 / model.k_u
        co[SMC_BIAS] = bias
        co[SMC_LIMIT] = current_limit_a
        co[SMC_DT] = dt_s
        co[SMC_BUMPLESS_TAU] = cfg.bumpless_tau_s
        g = cfg.observer
        co[SMC_SEED_MARGIN] = max(g.mu3 - g.disturbance_bound_m_s3, 0.0)
        co[SMC_SWITCHING] = _SWITCHING_CODE[self.switching]
        self.coeffs = co
        self.state = np.zeros(SMC_STATE_SIZE)
        warn_gains(cfg.observer, self.name)
        self.obs = SlidingModeObserver(model, cfg.observer, self._make_dob(),
                                       nominal.spool_time_constant_s)
        # The kernels' arguments, in their order (the arrays stay the same objects).
        self._ost = self.obs.state
        self._arrays = (self.state, co, self._ost, self.obs.coeffs, self.obs.dob_state,
                        self.obs.dob_coeffs)
        self._warm_up()

    def _make_dob(self) -> ChenDOB | None:
        return None

    def _warm_up(self) -> None:
        # Compile the kernels (or load them from the cache) now rather than in the first cycle,
        # on copies: the state is left as constructed.
        arrays = tuple(a.copy() for a in self._arrays)
        smc_reset(*arrays, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        smc_update(*arrays, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.dt_s)

    def reset(self, ref: RefSample, y_m: float, u_a: float) -> None:
        st, co, ost, oco, dst, dco = self._arrays
        smc_reset(st, co, ost, oco, dst, dco, ref.x_m, ref.v_m_s, ref.a_m_s2, ref.j_m_s3, y_m, u_a)

    def update(self, ref: RefSample, y_m: float, u_last_a: float, dt_s: float) -> float:
        st, co, ost, oco, dst, dco = self._arrays
        return smc_update(st, co, ost, oco, dst, dco, ref.x_m, ref.v_m_s, ref.a_m_s2,
                          ref.j_m_s3, y_m, u_last_a, dt_s)

    def terms(self) -> tuple[float, ...]:
        st = self.state
        ost = self._ost
        return (st.item(SMC_S), ost.item(OBS_X1), ost.item(OBS_X2), ost.item(OBS_X3),
                ost.item(OBS_D_HAT), st.item(SMC_U_SW), st.item(SMC_U_OFF))

    def innovation_m(self) -> float | None:
        ost = self._ost
        # the sample the observer last took minus its estimate
        return ost.item(OBS_Y_PREV) - ost.item(OBS_X1)


class SmcSDOb(SmcSOb):
    """SMC with the state observer and Chen's disturbance observer coupled to it (`reset` seeds
    d^ first, within the observer's margin)."""

    name: ClassVar[str] = "smc-sdob"

    def _make_dob(self) -> ChenDOB | None:
        assert self.cfg.dob_bandwidth_rad_s is not None
        return ChenDOB(self.cfg.dob_bandwidth_rad_s)


def make_smc(name: str, nominal: HydraulicParams, parsed: SmcConfig, dt_s: float,
             current_limit_a: float) -> Controller:
    """Build `smc-sob` or `smc-sdob` from its parsed gains (`parse_smc_gains`)."""
    if name == "smc-sob":
        if parsed.dob_bandwidth_rad_s is not None:
            raise ValueError("smc-sob: has no disturbance observer (dob)")
        return SmcSOb(nominal, parsed, dt_s, current_limit_a)
    if name == "smc-sdob":
        if parsed.dob_bandwidth_rad_s is None:
            raise ValueError("smc-sdob: dob.bandwidth_rad_s is required")
        return SmcSDOb(nominal, parsed, dt_s, current_limit_a)
    raise ValueError(f"unknown SMC controller {name!r}; expected one of {SMC_NAMES}")
