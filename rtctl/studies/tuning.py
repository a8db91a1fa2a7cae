"""Reproducible tuning study and loop-rate checks for smc-sob / smc-sdob (`rtctl tune`).

`study_lines` checks the configured smc-sdob observer + DOB pair at the loop rate, then runs
the paper's step and tracking scenarios on the loopback plant for the configured gains and for
the variations that justify them (switching term, observer sub-steps, spool-lag model, L,
variant, surface, c3, DOB bandwidth), one line per case. Off-line code: numpy and scipy are
fine here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rtctl.drivers.backends.loopback import LoopbackDriver
from rtctl.core.params import EncoderParams, HydraulicParams
from rtctl.runtime.clock import SimClock
from rtctl.config import LimitsConfig
from rtctl.controllers.base import Controller
from rtctl.controllers.dob import ChenDOB
from rtctl.controllers.model import ThirdOrderModel, third_order_model
from rtctl.controllers.observer_gains import ObserverGains
from rtctl.controllers.observers import SlidingModeObserver
from rtctl.reference.scenario import Scenario, make_reference
from rtctl.studies.hil_run import evaluate, hil_loop, run_on_loopback
from rtctl.telemetry.records import ArrayRecorder

__all__ = ["CaseResult", "run_case", "CoupledCheck", "coupled_observer_check", "exact_zoh",
           "study_lines", "STUDIED"]


@dataclass
class CaseResult:
    """Metrics (engineering units) of one closed-loop run, with its log."""

    metrics: dict[str, Any]
    end_stop_hits: int
    fault: str | None
    recorder: ArrayRecorder


def run_case(controller: Controller, plant: HydraulicParams, encoder: EncoderParams,
             scenario: Scenario, rate_hz: float, current_limit_a: float) -> CaseResult:
    """One scenario in lockstep on the loopback plant, through the real control loop (the
    session's assembly, without the safety hooks: the loop's finite-position check and clamp)."""
    period = 1.0 / rate_hz
    driver = LoopbackDriver(plant, encoder, period, scenario.disturbance,
                            scenario.initial_position_m)
    reference = make_reference(scenario.reference, period)
    rec = ArrayRecorder(int(round(scenario.duration_s * rate_hz)) + 1, controller.term_names)
    limits = LimitsConfig(current_limit_a=current_limit_a, safe_current_a=0.0)
    loop = hil_loop(driver, controller, reference, SimClock(), period_s=period, limits=limits,
                    recorder=rec)
    res = run_on_loopback(driver, loop, scenario.duration_s)
    return CaseResult(evaluate(scenario, rec, encoder.resolution_m), driver.plant.end_stop_hits,
                      res.fault, rec)


# --- loop-rate check of the coupled state observer + DOB on the nominal linear model --------

def exact_zoh(model: ThirdOrderModel, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH transition (Phi, Gamma) of the third-order model, inputs (k_u u + d)."""
    from scipy.linalg import expm

    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-model.a1, -model.a2, -model.a3]])
    m = np.zeros((4, 4))
    m[:3, :3] = a
    m[2, 3] = 1.0
    e = expm(m * dt_s)
    return e[:3, :3], e[:3, 3]


@dataclass
class CoupledCheck:
    """Outcome of `coupled_observer_check`, over the last half of the run."""

    stable: bool             # finite, |e1| within 10 counts, max |d - d^| within 2 max |d|
    accurate: bool           # stable, |e1| within 3 counts, RMS |d - d^| below 25 % of max |d|
    e1_max_m: float
    e2_rms_m_s: float
    d_err_rms_m_s3: float    # NaN without a DOB
    d_err_max_m_s3: float


def coupled_observer_check(model: ThirdOrderModel, gains: ObserverGains,
                           dob_bandwidth_rad_s: float | None, dt_s: float, *,
                           d_of_t=lambda t: -5000.0 - 2500.0 * math.sin(2 * math.pi * 0.3 * t),
                           u_of_t=lambda t: 2e-3 * math.sin(2 * math.pi * 0.5 * t),
                           x0: tuple[float, float, float] = (0.04, 0.0, 0.0),
                           seed_error_m: float = 5e-5, seed_error_m_s: float = 0.01,
                           resolution_m: float = 1e-5, duration_s: float = 2.0) -> CoupledCheck:
    """Run the observer (+ DOB) at the loop rate on the exact-ZOH nominal model with a known d.

    The coupled pair is a feedback loop (the DOB integrates kd * z3, the observer's model uses
    d^): it stays on its sliding mode only while kd is slow against the observer. The observer
    starts `seed_error_m` and `seed_error_m_s` off (a position error costs a2 times as much in
    xi3, which only the mu3 term removes: keep it to a few counts, as a seed at the measured y
    is) and y is quantised to `resolution_m`.
    """
    phi, gam = exact_zoh(model, dt_s)
    dob = ChenDOB(dob_bandwidth_rad_s) if dob_bandwidth_rad_s is not None else None
    obs = SlidingModeObserver(model, replace(gains, model_valve_lag=False), dob)  # no spool here
    x = np.array(x0, dtype=float)
    q = resolution_m
    n = int(round(duration_s / dt_s))
    obs.reset(round((x[0] + seed_error_m) / q) * q, x[1] + seed_error_m_s)
    e1 = np.zeros(n)
    e2 = np.zeros(n)
    de = np.zeros(n)
    d_max = 0.0
    for k in range(n):
        t = k * dt_s
        u = u_of_t(t)
        x = phi @ x + gam * (model.k_u * u + d_of_t(t + 0.5 * dt_s))
        obs.step(math.floor(x[0] / q + 0.5) * q, u, dt_s)
        if not all(math.isfinite(v) for v in (obs.x1, obs.x2, obs.d_hat)):
            return CoupledCheck(False, False, math.inf, math.inf, math.inf, math.inf)
        d_true = d_of_t(t + dt_s)
        d_max = max(d_max, abs(d_true))
        e1[k] = x[0] - obs.x1
        e2[k] = x[1] - obs.x2
        de[k] = d_true - obs.d_hat
    h = n // 2
    e1m = float(np.max(np.abs(e1[h:])))
    e2r = float(np.sqrt(np.mean(e2[h:] ** 2)))
    if dob is None:
        return CoupledCheck(e1m <= 10 * q, e1m <= 3 * q, e1m, e2r, math.nan, math.nan)
    der = float(np.sqrt(np.mean(de[h:] ** 2)))
    dem = float(np.max(np.abs(de[h:])))
    stable = e1m <= 10 * q and dem <= 2.0 * d_max
    return CoupledCheck(stable, stable and e1m <= 3 * q and der <= 0.25 * d_max, e1m, e2r, der, dem)


# --- the study ------------------------------------------------------------------------------

_STEP_KEYS = ("rise_time_s", "steady_state_error_mm", "max_abs_error_mm", "sum_abs_du_ma")
_TRACK_KEYS = ("max_abs_error_mm", "rms_error_mm", "sum_abs_du_ma")


def _variants(base: Mapping[str, Any], name: str, quick: bool) -> Iterable[tuple[str, dict]]:
    """(label, config section) pairs: the configured section, then one change at a time."""
    def changed(**kw: Any) -> dict:
        out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
        for k, v in kw.items():
            if isinstance(v, Mapping):
                out[k] = {**out.get(k, {}), **v}
            else:
                out[k] = v
        return out

    yield "configured", changed()
    yield "switching sign", changed(switching="sign")
    yield "switching implicit", changed(switching="implicit")
    if quick:
        return
    obs = base.get("observer", {})
    yield "observer 1 sub-step", changed(observer={"substeps": 1})
    yield "observer without valve lag", changed(observer={"model_valve_lag": False})
    if obs.get("variant", "levant") == "levant" and "lipschitz_m_s3" in obs:
        lip = float(obs["lipschitz_m_s3"])
        yield f"observer L x0.3 ({0.3 * lip:.3g})", changed(observer={"lipschitz_m_s3": 0.3 * lip})
        yield f"observer L x3 ({3 * lip:.3g})", changed(observer={"lipschitz_m_s3": 3 * lip})
        # the paper's exponents, gains matched to Levant's at one count of error e0:
        # mu1 |e0|^(1/2) = 2 L^(1/3) |e0|^(2/3), mu2 |e0|^(1/2) = 2.12 L^(2/3) |e0|^(1/3)
        e0 = 1e-5
        paper = {k: v for k, v in obs.items() if k != "lipschitz_m_s3"}
        paper.update(variant="paper", mu1=2.0 * lip ** (1 / 3) * e0 ** (1 / 6),
                     mu2=2.12 * lip ** (2 / 3) * e0 ** (-1 / 6), mu3=1.1 * lip)
        paper.setdefault("disturbance_bound_m_s3", lip)
        yield "observer paper, matched gains", {**changed(), "observer": paper}
    # closed-loop poles all at 100 rad/s: the law must cancel the hydraulic mode
    yield "surface explicit, poles at 100 rad/s", changed(surface="explicit", c1_1_s2=1e4,
                                                          c2_1_s=200.0)
    c3 = float(base["c3_1_s"])
    yield f"c3 x0.5 ({0.5 * c3:g} 1/s)", changed(c3_1_s=0.5 * c3)
    yield f"c3 x2 ({2 * c3:g} 1/s)", changed(c3_1_s=2 * c3)
    if name == "smc-sdob":
        kd = float(base["dob"]["bandwidth_rad_s"])
        yield f"DOB kd x0.5 ({0.5 * kd:g} rad/s)", changed(dob={"bandwidth_rad_s": 0.5 * kd})
        yield f"DOB kd x2 ({2 * kd:g} rad/s)", changed(dob={"bandwidth_rad_s": 2 * kd})


def _fmt(v: Any) -> str:
    if v is None:
        return "  n/a "
    return f"{v:7.4g}"


# The controllers whose gains the study varies (their sections of the config).
STUDIED = ("smc-sob", "smc-sdob")


def study_lines(config_path: str | Path, rate_hz: float | None = None, quick: bool = False) -> Iterator[str]:
    """The study's output, a line at a time as each case completes. The config (a path or a
    shipped name) is read and checked before the first line (ConfigError)."""
    from rtctl.config import load_config_data, parse_config, resolve_config_path
    from rtctl.controllers.smc import make_smc, parse_smc_gains
    from rtctl.core.schema import Reader
    from rtctl.core.schema import ConfigError
    from rtctl.reference.scenario import load_scenario

    path = resolve_config_path(config_path)
    data = load_config_data(path, (path.resolve(),))
    cfg = parse_config(data, str(path))
    sections = data.get("controllers") or {}
    for name in STUDIED:
        if not isinstance(sections.get(name), Mapping):
            raise ConfigError(f"{path}: controllers: no {name} section (the study varies its gains)")
    rate = rate_hz or cfg.loop.rate_hz
    limit = cfg.limits.current_limit_a
    scenarios = [load_scenario(n, cfg.plant.stroke_m) for n in ("step", "tracking")]
    m = third_order_model(cfg.model)
    yield (f"nominal model: a1 = {m.a1:.4g} 1/s^3, a2 = {m.a2:.4g} 1/s^2, a3 = {m.a3:.4g} 1/s, "
           f"k_u = {m.k_u:.4g} m/s^3/A; omega_h = {m.omega_h_rad_s:.4g} rad/s, "
           f"Nyquist = {math.pi * rate:.4g} rad/s at {rate:g} Hz")
    g = cfg.controllers["smc-sdob"]
    chk = coupled_observer_check(m, g.observer, g.dob_bandwidth_rad_s, 1.0 / rate)
    yield (f"smc-sdob observer + DOB on the nominal model at {rate:g} Hz: stable = {chk.stable}, "
           f"accurate = {chk.accurate}, RMS |d - d^| = {chk.d_err_rms_m_s3:.4g} m/s^3, "
           f"max |e1| = {chk.e1_max_m * 1e3:.4g} mm")
    yield (f"{'controller / case':50s} | step: rise_s  sse_mm  maxe_mm  sumdu_mA | "
           f"track: maxe_mm  rms_mm  sumdu_mA | end-stop hits")
    for name in STUDIED:
        for label, section in _variants(sections[name], name, quick):
            cells = []
            hits = ""
            for sc in scenarios:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)   # Eq. 22 on the paper variant
                    ctl = make_smc(name, cfg.model, parse_smc_gains(name, Reader(cfg.source, section, f"controllers.{name}")),
                                   1.0 / rate, limit)
                r = run_case(ctl, cfg.plant, cfg.encoder, sc, rate, limit)
                hits += f" {r.end_stop_hits}" + (" FAULT" if r.fault else "")
                keys = _STEP_KEYS if sc.step is not None else _TRACK_KEYS
                cells.append(" ".join(_fmt(r.metrics.get(k)) for k in keys))
            yield f"{name + ' / ' + label:50s} | {cells[0]} | {cells[1]} |{hits}"
