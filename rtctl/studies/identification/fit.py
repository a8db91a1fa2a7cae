"""Grey-box fit of the plant's physical parameters to a logged run (multiple shooting).

The plant is an integrator (piston speed ~ valve current), so one open-loop simulation of a
long closed-loop log drifts with any error. The log is cut into short segments instead
(0.1 s); each is simulated from its own start, driven by the logged current, with the spool
where the current history put it and the pressure and speed at their quasi-static values
(`simulate`). Each segment's unknown position offset (quantisation, noise) is projected out
(its mean residual; variable projection), so the parameters are fitted to the shape of the
motion. The measured position is the simulated one `delay` periods earlier (fractional,
linear interpolation): the encoder's and the link's transport delay.

Fitted: the valve's no-load flow at rated current (the gain the SMCs divide by), its null
bias, the spool time constant, the delay, and the leakage with the two loads that drive
flow through it, the centring spring and the seal friction. The piston of a stiff servo
moves at v ~ (Q(xv, P_L) - Ctl P_L) / Ap with Ap P_L ~ k x + b v + F_friction(v): the
leakage flow of the spring load is a position-dependent speed that would pass for a null
bias, that of the friction a dead band that would pass for a lower flow gain, so all three
are fitted (their products with Ctl are what the log pins down; the SEs and correlations
say how well each alone is). The breakaway friction keeps its ratio to the sliding one.
Mass, bulk modulus and damping are checked for identifiability and kept at the config's
values when the log cannot tell them (`FitResult.not_identified` says why, with figures).

Standard errors: cov = s^2 (J^T J)^-1 from the Jacobian at the solution; because the
residuals within a segment are correlated (quantisation, unmodelled load), the segment-
clustered (sandwich) covariance is computed as well and the larger of the two is reported.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rtctl.core.params import HydraulicParams
from rtctl.studies.identification.log import IdentLog
from rtctl.studies.identification.segments import (MAX_DELAY, Segments, cut_segments, fit_substeps,
                                                   predict)
from rtctl.studies.identification.simulate import simulate_segments
from rtctl.studies.identification.validation import nrmse_fit_percent, validate
from rtctl.core.units import L_MIN, MA, MS

SEGMENT_S = 0.1                 # fit segments: short enough that drift is small, long for the bias
MIN_DELAY = -0.9                # (see identify: no bound at the physical 0)
IDENTIFIABLE_REL_SE = 0.1
METHOD = "trf"       # a parameter is called identifiable when its relative SE is below this


@dataclass(frozen=True, slots=True)
class Parameter:
    """A fitted quantity: config key (engineering units), bounds, finite-difference step."""

    key: str
    low: float
    high: float
    step: float


def _flow(p: HydraulicParams) -> float:
    return p.rated_flow_m3_s / L_MIN


def _set_flow(p: HydraulicParams, value: float) -> HydraulicParams:
    return dataclasses.replace(p, area_gradient_m=p.area_gradient_m * value * L_MIN / p.rated_flow_m3_s)


def _set_friction(p: HydraulicParams, value: float) -> HydraulicParams:
    ratio = p.static_friction_n / p.coulomb_friction_n if p.coulomb_friction_n > 0.0 else 1.0
    return dataclasses.replace(p, coulomb_friction_n=value, static_friction_n=value * ratio)


# key -> (get in the key's unit, put)
_ACCESS: dict[str, tuple[Any, Any]] = {
    "rated_flow_l_min": (_flow, _set_flow),
    "valve_null_bias_ma": (lambda p: p.valve_null_bias_a / MA,
                           lambda p, v: dataclasses.replace(p, valve_null_bias_a=v * MA)),
    "spool_time_constant_ms": (lambda p: p.spool_time_constant_s / MS,
                               lambda p, v: dataclasses.replace(p, spool_time_constant_s=v * MS)),
    "leakage_m5_per_n_s": (lambda p: p.leakage_m5_per_n_s,
                           lambda p, v: dataclasses.replace(p, leakage_m5_per_n_s=v)),
    "coulomb_friction_n": (lambda p: p.coulomb_friction_n, _set_friction),
    "bulk_modulus_pa": (lambda p: p.bulk_modulus_pa,
                        lambda p, v: dataclasses.replace(p, bulk_modulus_pa=v)),
    "mass_kg": (lambda p: p.mass_kg, lambda p, v: dataclasses.replace(p, mass_kg=v)),
    "damping_n_s_per_m": (lambda p: p.damping_n_s_per_m,
                          lambda p, v: dataclasses.replace(p, damping_n_s_per_m=v)),
    "spring_n_per_m": (lambda p: p.spring_n_per_m,
                       lambda p, v: dataclasses.replace(p, spring_n_per_m=v)),
}
DELAY_KEY = "delay_samples"
FITTED = ("rated_flow_l_min", "valve_null_bias_ma", "spool_time_constant_ms", "leakage_m5_per_n_s",
          "spring_n_per_m", "coulomb_friction_n")
CHECKED = ("bulk_modulus_pa", "mass_kg", "damping_n_s_per_m")


def held_spread(prior: HydraulicParams, uncertainty: Any) -> dict[str, float]:
    """Standard deviation of each held parameter over an uncertainty set (uniform in its range)."""
    out = {}
    for rng in uncertainty.ranges:
        if rng.name in CHECKED:
            nominal = _ACCESS[rng.name][0](prior)
            width = (rng.high - rng.low) * (nominal if rng.kind == "factor" else 1.0)
            out[rng.name] = abs(width) / math.sqrt(12.0)
    return out


def _parameters(prior: HydraulicParams, fitted: Sequence[str] = ()) -> list[Parameter]:
    flow = _flow(prior)
    tau = prior.spool_time_constant_s / MS
    ctl = max(prior.leakage_m5_per_n_s, 1e-13)
    every = [Parameter("rated_flow_l_min", 0.2 * flow, 5.0 * flow, 1e-4 * flow),
            Parameter("valve_null_bias_ma", -0.25 * prior.rated_current_a / MA,
                      0.25 * prior.rated_current_a / MA, 1e-4 * prior.rated_current_a / MA),
            Parameter("spool_time_constant_ms", 0.02 * tau, 20.0 * tau, 1e-3 * tau),
            Parameter("leakage_m5_per_n_s", 0.0, 100.0 * ctl, 1e-2 * ctl),
            Parameter("spring_n_per_m", 0.0, 20.0 * max(prior.spring_n_per_m, 100.0),
                      1e-2 * max(prior.spring_n_per_m, 100.0)),
            Parameter("coulomb_friction_n", 0.0, 5.0 * max(prior.coulomb_friction_n, 10.0),
                      1e-2 * max(prior.coulomb_friction_n, 10.0))]
    return [p for p in every if p.key in (fitted or FITTED)]


def with_values(prior: HydraulicParams, values: dict[str, float]) -> HydraulicParams:
    """`prior` with the given config-key values (key's unit) put in."""
    p = prior
    for key, value in values.items():
        p = _ACCESS[key][1](p, value)
    return p


@dataclass
class FitResult:
    """What `identify` found; values and standard errors in the config keys' units."""

    source: str
    values: dict[str, float]
    se: dict[str, float]
    se_iid: dict[str, float]
    correlation: list[list[float]]
    names: list[str]
    prior: dict[str, float]
    params: HydraulicParams                 # the prior with the identified values
    residual_rms_m: float
    segments: int
    samples: int
    fit_percent: float                      # on the fitted log's segments
    validation: dict[str, Any] | None = None
    not_identified: dict[str, dict[str, float | str]] = field(default_factory=dict)
    se_held: dict[str, float] = field(default_factory=dict)   # from the held parameters' spread
    wall_s: float = 0.0
    evaluations: int = 0
    residual_trace: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def total_se(self, key: str) -> float:
        """The fit's SE and the held parameters' share, combined."""
        return math.hypot(self.se[key], self.se_held.get(key, 0.0))

    def summary(self) -> dict[str, Any]:
        return {"log": self.source, "parameters": {
                    k: {"value": self.values[k], "se": self.se[k], "se_iid": self.se_iid[k],
                        "se_held": self.se_held.get(k), "total_se": self.total_se(k),
                        "prior": self.prior.get(k)} for k in self.names},
                "correlation": {"names": self.names, "matrix": self.correlation},
                "not_identified": self.not_identified,
                "residual_rms_um": self.residual_rms_m * 1e6, "fit_percent": self.fit_percent,
                "segments": self.segments, "samples": self.samples,
                "validation": self.validation, "wall_s": self.wall_s, "evaluations": self.evaluations}


@dataclass
class _Point:
    """A point's residuals and what its Jacobian needs."""

    key: bytes
    neighbours: list[HydraulicParams]       # theta + steps[i] along parameter i
    steps: list[float]
    substeps: int
    pred: np.ndarray                        # (S, length) predicted position at theta
    dpred: np.ndarray                       # d pred / d delay
    r: np.ndarray                           # residuals (counts)
    J: np.ndarray | None = None             # their Jacobian, once asked for


class _Problem:
    """Residuals and their Jacobian for least_squares: the point's simulation for the residuals,
    its finite-difference neighbours' (one batch) when the Jacobian is asked for there;
    `evaluations` counts the points."""

    def __init__(self, log: IdentLog, seg: Segments, prior: HydraulicParams, params: list[Parameter],
                 resolution_m: float) -> None:
        self.log, self.seg, self.prior, self.params = log, seg, prior, params
        self.scale = 1.0 / resolution_m         # residuals in encoder counts
        rows = seg.starts[:, None] + seg.pad + np.arange(seg.length)[None, :]
        self.w = log.compared[rows].astype(float)          # (S, length): 1 where compared
        self.weighted = not bool(self.w.all())
        self.compared = int(self.w.sum())
        self.y = np.where(self.w > 0.0, log.y_m[rows], 0.0)
        self.x0 = log.y_m[seg.starts]
        self.evaluations = 0
        self._point: _Point | None = None            # the last point evaluated
        self._with_jacobian: _Point | None = None    # the last with its Jacobian: at the end, the solution

    def candidate(self, theta: np.ndarray) -> HydraulicParams:
        return with_values(self.prior, {p.key: float(v) for p, v in zip(self.params, theta[:-1])})

    def simulate(self, cands: Sequence[HydraulicParams], substeps: int | None = None) -> np.ndarray:
        # the fitted friction sets the stiffest rate: the sub-step follows the candidates
        if substeps is None:
            substeps = max(fit_substeps(c, self.log.period_s) for c in cands)
        return simulate_segments(cands, self.log.u_a, self.seg.starts, self.seg.length + self.seg.pad,
                                 self.x0, self.log.period_s, substeps)

    def _project(self, e: np.ndarray) -> np.ndarray:
        """Remove each segment's mean along the last axis (the unknown offset); rows not
        compared weigh nothing."""
        if not self.weighted:
            return e - e.mean(axis=-1, keepdims=True)
        w = self.w
        return w * (e - (w * e).sum(axis=-1, keepdims=True) / w.sum(axis=-1, keepdims=True))

    def point(self, theta: np.ndarray) -> _Point:
        """The residuals at theta: the point alone is simulated, at the sub-step its
        finite-difference neighbours will share (their Jacobian is only asked for at some)."""
        key = theta.tobytes()
        for pt in (self._point, self._with_jacobian):
            if pt is not None and pt.key == key:
                return pt
        self.evaluations += 1
        cands, steps = [self.candidate(theta)], []
        for i, p in enumerate(self.params):
            t = theta.copy()
            steps.append(p.step if t[i] + p.step <= p.high else -p.step)
            t[i] += steps[-1]
            cands.append(self.candidate(t))
        substeps = max(fit_substeps(c, self.log.period_s) for c in cands)
        pred, dpred = predict(self.simulate(cands[:1], substeps), float(theta[-1]), self.seg.pad, self.seg.length)
        r = self._project(pred[0] - self.y) * self.scale
        self._point = _Point(key, cands[1:], steps, substeps, pred[0], dpred[0], r.ravel())
        return self._point

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pt = self.point(theta)
        if pt.J is None:
            sims = self.simulate(pt.neighbours, pt.substeps)
            pred, _ = predict(sims, float(theta[-1]), self.seg.pad, self.seg.length)
            cols = [self._project(pred[i] - pt.pred).ravel() * (self.scale / h) for i, h in enumerate(pt.steps)]
            cols.append(self._project(pt.dpred).ravel() * self.scale)
            pt.J = np.column_stack(cols)
            self._with_jacobian = pt
        return pt.r, pt.J

    def fun(self, theta: np.ndarray) -> np.ndarray:
        return self.point(theta).r

    def jac(self, theta: np.ndarray) -> np.ndarray:
        return self.evaluate(theta)[1]


def _normal_inverse(J: np.ndarray) -> np.ndarray:
    """(J^T J)^-1 with the columns scaled to unit norm first: the parameters' units differ by
    twenty orders of magnitude (Pa, m^5/(N s)), which a plain pseudo-inverse would truncate."""
    norms = np.linalg.norm(J, axis=0)
    norms = np.where(norms > 0.0, norms, 1.0)
    inv = np.linalg.pinv((J / norms).T @ (J / norms), rcond=1e-12)
    return inv / np.outer(norms, norms)


def _covariances(J: np.ndarray, r: np.ndarray, seg: Segments, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """(classical s^2 (J^T J)^-1, segment-clustered sandwich) covariances."""
    jtj_inv = _normal_inverse(J)
    s2 = float(r @ r) / max(dof, 1)
    classical = s2 * jtj_inv
    n = seg.length
    meat = np.zeros_like(jtj_inv)
    for j in range(seg.count):
        g = J[j * n:(j + 1) * n].T @ r[j * n:(j + 1) * n]
        meat += np.outer(g, g)
    clustered = jtj_inv @ meat @ jtj_inv * (seg.count / max(seg.count - J.shape[1], 1))
    return classical, clustered


def _identifiability(problem: _Problem, theta: np.ndarray, J: np.ndarray, r: np.ndarray,
                     spread: dict[str, float]) -> tuple[dict[str, dict], np.ndarray]:
    """For each parameter not fitted: the SE it would have if it were freed, and how much a
    +-50 % change of it moves the simulated position, beside the residual. Also the standard
    deviation of the fitted values that the held parameters cause over their `spread` (the
    standard deviation of each held value in the uncertainty set): dtheta = -J^+ j_k dk."""
    prior = problem.candidate(theta)
    free = {p.key for p in problem.params}
    keys = [k for k in CHECKED if _ACCESS[k][0](prior) > 0.0 and k not in free]
    cands = [prior] + [_ACCESS[k][1](prior, 1.01 * _ACCESS[k][0](prior)) for k in keys]
    sims = problem.simulate(cands)
    pred, _ = predict(sims, float(theta[-1]), problem.seg.pad, problem.seg.length)
    rms_res = float(np.sqrt(r @ r / problem.compared)) / problem.scale
    dof = problem.compared - J.shape[1] - problem.seg.count
    s2 = float(r @ r) / max(dof, 1)
    jtj_inv = _normal_inverse(J)
    held_var = np.zeros(J.shape[1])
    out: dict[str, dict] = {}
    for i, k in enumerate(keys):
        value = _ACCESS[k][0](prior)
        col = problem._project(pred[i + 1] - pred[0]).ravel() * problem.scale / (0.01 * value)
        cov = s2 * _normal_inverse(np.column_stack([J, col]))
        rel = math.sqrt(max(cov[-1, -1], 0.0)) / value
        effect = 0.5 * value * float(np.sqrt(col @ col / problem.compared)) / problem.scale
        shift = -(jtj_inv @ (J.T @ col))          # fitted values per unit of k
        held_var += (shift * spread.get(k, 0.0)) ** 2
        identifiable = rel < IDENTIFIABLE_REL_SE and effect > rms_res
        out[k] = {"value": value, "relative_se_if_fitted": rel, "effect_of_50_percent_um": effect * 1e6,
                  "residual_rms_um": rms_res * 1e6, "identifiable": identifiable,
                  "reason": (f"{'identifiable' if identifiable else 'not identifiable'}, kept at the "
                             f"config's value: a +-50 % change moves the position by {effect * 1e6:.2g} um "
                             f"RMS (residual {rms_res * 1e6:.2g} um RMS); relative SE if fitted "
                             f"{100 * rel:.3g} %")}
    return out, np.sqrt(held_var)


def identify(log: IdentLog, prior: HydraulicParams, *, resolution_m: float,
             validation: IdentLog | None = None, spread: dict[str, float] | None = None,
             fitted: Sequence[str] = ()) -> FitResult:
    """Fit `FITTED` and the delay to `log`, starting from (and around) `prior`.

    `spread`: standard deviation (key's unit) of each held parameter over the uncertainty
    set (`held_spread`); the fitted values' sensitivity to them is reported as `se_held`.
    BLAS runs on one thread meanwhile: its matrices here are tall and 7 columns wide, where
    threads gain nothing, and OpenBLAS's, spinning between calls, take a core from the
    simulation (on 2 busy cores the fit took 5.5 s instead of 2.0 s).
    """
    import scipy.linalg  # noqa: F401 - loads scipy's own BLAS, which the limit reaches only once loaded
    from threadpoolctl import threadpool_limits

    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        result = _identify(log, prior, resolution_m, validation, spread, fitted)
    result.wall_s = time.perf_counter() - start
    return result


def _identify(log: IdentLog, prior: HydraulicParams, resolution_m: float, validation: IdentLog | None,
              spread: dict[str, float] | None, fitted: Sequence[str]) -> FitResult:
    from scipy.optimize import least_squares   # a study tool's dependency, imported only here

    seg = cut_segments(log, SEGMENT_S, prior.stroke_m)
    params = _parameters(prior, fitted)
    if seg.count < 2 * (len(params) + 1):
        raise ValueError(f"{log.source}: only {seg.count} usable {SEGMENT_S:g} s segments "
                         f"(need {2 * (len(params) + 1)}; the end stops and invalid cycles are left out)")
    problem = _Problem(log, seg, prior, params, resolution_m)
    theta0 = np.array([_ACCESS[p.key][0](prior) for p in params] + [0.5])
    # The delay may go a little below 0 (prediction ahead): a bound at the true value (0 on
    # the loopback plant) would slow the trust region down near it and bias the estimate.
    lower = np.array([p.low for p in params] + [MIN_DELAY])
    upper = np.array([p.high for p in params] + [float(MAX_DELAY)])
    # trf: the leakage-spring-friction valley is long and flat; trf follows it (~30-40
    # evaluations), dogbox stops early in it with the flow gain up to 3 % off.
    scale = np.array([max(abs(v), 100.0 * p.step) for p, v in zip(params, theta0)] + [1.0])
    sol = least_squares(problem.fun, theta0, jac=problem.jac, bounds=(lower, upper), x_scale=scale,
                        method=METHOD, xtol=1e-8, ftol=1e-8, max_nfev=40)
    theta = sol.x
    r, J = problem.evaluate(theta)
    names = [p.key for p in params] + [DELAY_KEY]
    dof = problem.compared - len(theta) - seg.count
    classical, clustered = _covariances(J, r, seg, dof)
    se_iid = np.sqrt(np.maximum(np.diag(classical), 0.0))
    se_cl = np.sqrt(np.maximum(np.diag(clustered), 0.0))
    se = np.maximum(se_iid, se_cl)
    cov = clustered if float(np.sum(se_cl)) >= float(np.sum(se_iid)) else classical
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    identified = problem.candidate(theta)
    values = {n: float(v) for n, v in zip(names, theta)}
    prior_values = {p.key: _ACCESS[p.key][0](prior) for p in params}
    # r is the error less each segment's own offset (left free by the fit), in counts
    error = (r / problem.scale).reshape(seg.count, seg.length)
    fit_percent = nrmse_fit_percent(error, problem.y, problem.w > 0.0)
    result = FitResult(
        source=log.source, values=values, se=dict(zip(names, map(float, se))),
        se_iid=dict(zip(names, map(float, se_iid))), correlation=corr.round(4).tolist(), names=names,
        prior=prior_values, params=identified, residual_rms_m=float(np.sqrt(r @ r / problem.compared)) / problem.scale,
        segments=seg.count, samples=problem.compared, fit_percent=fit_percent,
        residual_trace={"t_s": log.t_s[seg.starts[:, None] + seg.pad + np.arange(seg.length)].ravel(),
                        "residual_m": r / problem.scale})
    result.not_identified, held = _identifiability(problem, theta, J, r, spread or {})
    result.se_held = dict(zip(names, map(float, held)))
    if validation is not None:
        result.validation = validate(validation, identified, values[DELAY_KEY], prior.stroke_m, resolution_m)
    result.evaluations = problem.evaluations
    return result
