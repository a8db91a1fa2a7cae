"""The state observer's gains (paper Eq. 17-22, docs/model.md 3.3): variants, Levant's scaling,
the current schedule's settings, their check against Eq. 22, and their config section.

The observer that uses them is rtctl/controllers/observers.py (its module docstring explains
the variants and the input-gain schedule).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

from rtctl.core.schema import Reader
from rtctl.core.units import MS

__all__ = ["VARIANTS", "LEVANT_COEFFS", "ObserverGains", "check_gains", "warn_gains", "eq22_bound"]

VARIANTS = ("paper", "levant")
# Levant's non-recursive second-order differentiator: mu_i = k_i L^(i/3).
LEVANT_COEFFS = (2.0, 2.12, 1.1)


@dataclass(frozen=True, slots=True)
class ObserverGains:
    """Correction gains (SI) and discretisation of the state observer.

    Units: paper mu1 m^0.5/s, mu2 m^0.5/s^2; levant mu1 m^(1/3)/s, mu2 m^(2/3)/s^2; mu3 m/s^3.
    `disturbance_bound_m_s3` is the C_h of Eq. 21-22: the bound on what the observer's model
    does not know (d - d^ and model error) that the gain check tests the gains against.
    """

    variant: str
    mu1: float
    mu2: float
    mu3: float
    disturbance_bound_m_s3: float
    substeps: int = 1
    model_valve_lag: bool = False   # feed the model k_u * (u through the nominal spool lag tau_v)
    input_gain_error: float = 0.0   # rho: |k_u,true / k_u - 1| the gains are scheduled for (levant)
    gain_hold_s: float = 0.1        # release time constant of the current's peak in the schedule

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"observer variant must be one of {VARIANTS}, got {self.variant!r}")
        for k in ("mu1", "mu2", "mu3"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"observer {k} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.disturbance_bound_m_s3) and self.disturbance_bound_m_s3 >= 0.0):
            raise ValueError("observer disturbance_bound_m_s3 must be >= 0")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 64):
            raise ValueError(f"observer substeps must be an integer in 1..64, got {self.substeps!r}")
        if not (math.isfinite(self.input_gain_error) and 0.0 <= self.input_gain_error <= 10.0):
            raise ValueError("observer input_gain_error must be in 0..10 (a fraction of k_u)")
        if self.input_gain_error > 0.0 and self.variant != "levant":
            raise ValueError("observer input_gain_error schedules levant gains only")
        if not (math.isfinite(self.gain_hold_s) and self.gain_hold_s > 0.0):
            raise ValueError("observer gain_hold_s must be > 0")

    @property
    def lipschitz_m_s3(self) -> float:
        """L of the levant gains (mu3 / 1.1)."""
        return self.mu3 / LEVANT_COEFFS[2]

    @classmethod
    def levant(cls, lipschitz_m_s3: float, substeps: int = 1,
               disturbance_bound_m_s3: float | None = None,
               model_valve_lag: bool = False, input_gain_error: float = 0.0,
               gain_hold_s: float = 0.1) -> ObserverGains:
        """Levant gains mu_i = k_i L^(i/3), k = (2, 2.12, 1.1)."""
        lip = float(lipschitz_m_s3)
        if not lip > 0.0:
            raise ValueError(f"observer lipschitz_m_s3 must be > 0, got {lipschitz_m_s3!r}")
        k1, k2, k3 = LEVANT_COEFFS
        bound = lip if disturbance_bound_m_s3 is None else disturbance_bound_m_s3
        return cls("levant", k1 * lip ** (1 / 3), k2 * lip ** (2 / 3), k3 * lip, bound, substeps,
                   model_valve_lag, input_gain_error, gain_hold_s)

    @classmethod
    def from_reader(cls, r: Reader) -> ObserverGains:
        """From a config section: `variant`, `substeps`, `model_valve_lag`,
        `disturbance_bound_m_s3`, and either `lipschitz_m_s3` (levant: gains scaled from L,
        optionally scheduled by `input_gain_error` and `gain_hold_ms`) or `mu1`, `mu2`, `mu3`."""
        variant = r.string("variant", "levant", choices=VARIANTS)
        substeps = r.integer("substeps", 1, ge=1, le=64)
        lag = r.boolean("model_valve_lag", False)
        has_mu = [r.has(k) for k in ("mu1", "mu2", "mu3")]
        if r.has("lipschitz_m_s3"):
            if variant != "levant":
                raise r.error("lipschitz_m_s3", "sets levant gains; use mu1..mu3 for variant paper")
            if any(has_mu):
                raise r.error("lipschitz_m_s3", "give either lipschitz_m_s3 or mu1..mu3, not both")
            lip = r.number("lipschitz_m_s3", gt=0.0)
            bound = r.number("disturbance_bound_m_s3", lip, ge=0.0)
            rho = r.number("input_gain_error", 0.0, ge=0.0, le=10.0)
            hold = r.number("gain_hold_ms", 100.0, gt=0.0, le=1e5) * MS
            g = cls.levant(lip, substeps, bound, lag, rho, hold)
        else:
            if not all(has_mu):
                raise r.error(None, "give mu1, mu2 and mu3 (or lipschitz_m_s3 for variant levant)")
            g = cls(variant, r.number("mu1", gt=0.0), r.number("mu2", gt=0.0),
                    r.number("mu3", gt=0.0), r.number("disturbance_bound_m_s3", ge=0.0),
                    substeps, lag)
        r.done()
        return g


def eq22_bound(mu3: float, c_h: float, p: float = 0.0) -> float:
    """Lower bound on mu1 and mu2 from Eq. 22 (inf when mu3 <= C_h).

    Read as in Davila et al. 2005, whom the paper cites: sqrt(2/(mu3 - C_h)) (mu3 + C_h)(1+p)/(1-p);
    the printed Eq. 22 takes the whole product under the root, which is not dimensionally
    consistent. The condition asks for some 0 < p < 1, so p -> 0 gives the weakest bound.
    """
    if mu3 <= c_h:
        return math.inf
    return math.sqrt(2.0 / (mu3 - c_h)) * (mu3 + c_h) * (1.0 + p) / (1.0 - p)


def check_gains(g: ObserverGains) -> tuple[str, ...]:
    """Violated gain conditions, as one message each (empty when all hold).

    paper variant: Eq. 22 (a super-twisting condition; for the third-order chain it is the
    paper's heuristic, not a proof). levant variant: L = mu3 / 1.1 must bound C_h and mu1, mu2
    must be at least Levant's k_i L^(i/3) (a sufficient set, docs/model.md 4).
    """
    out: list[str] = []
    c_h = g.disturbance_bound_m_s3
    if g.mu3 <= c_h:
        out.append(f"mu3 = {g.mu3:.4g} m/s^3 must exceed C_h = {c_h:.4g} m/s^3")
    if g.variant == "paper":
        bound = eq22_bound(g.mu3, c_h)
        for name, mu in (("mu1", g.mu1), ("mu2", g.mu2)):
            if not mu > bound:
                out.append(f"{name} = {mu:.4g} violates Eq. 22: must exceed {bound:.4g}")
    else:
        lip = g.mu3 / LEVANT_COEFFS[2]
        for name, mu, k, e in (("mu1", g.mu1, LEVANT_COEFFS[0], 1 / 3),
                               ("mu2", g.mu2, LEVANT_COEFFS[1], 2 / 3)):
            need = k * lip ** e
            if mu < need * (1.0 - 1e-9):
                out.append(f"{name} = {mu:.4g} below Levant's {k} L^{e:.3g} = {need:.4g} "
                           f"for L = mu3/1.1 = {lip:.4g} m/s^3")
    return tuple(out)


def warn_gains(g: ObserverGains, who: str = "observer") -> tuple[str, ...]:
    """`check_gains`, issuing one `UserWarning` per violated condition."""
    msgs = check_gains(g)
    for m in msgs:
        warnings.warn(f"{who}: {m}", UserWarning, stacklevel=2)
    return msgs
