"""Speed of Plant.step at the control period: simulated seconds per wall second.

Run: python -m hil.bench_plant
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

from hil.params import HydraulicParams
from hil.plant import Plant

_TESTBED = Path(__file__).resolve().parents[1] / "configs" / "testbed.yaml"


def testbed_params(path: Path = _TESTBED) -> HydraulicParams:
    """The `plant` section of the test-bed config in SI.

    A small reader so the physics package stays independent of rtctl; it
    applies the conversions documented in the config itself.
    """
    import yaml  # only the benchmark needs it

    with open(path, encoding="utf-8") as fh:
        c = yaml.safe_load(fh)["plant"]
    ps = c["supply_pressure_bar"] * 1e5
    rho = c["density_kg_m3"]
    q = c["rated_flow_l_min"] * 1e-3 / 60.0
    cd = c["discharge_coeff"]
    xv = c["spool_stroke_at_rated_mm"] * 1e-3
    i_rated = c["rated_current_ma"] * 1e-3
    return HydraulicParams(
        piston_area_m2=c["piston_area_m2"],
        discharge_coeff=cd,
        area_gradient_m=q / (cd * xv * math.sqrt(ps / rho)),
        spool_gain_m_per_a=xv / i_rated,
        supply_pressure_pa=ps,
        density_kg_m3=rho,
        total_volume_m3=c["total_volume_m3"],
        mass_kg=c["mass_kg"],
        bulk_modulus_pa=c["bulk_modulus_pa"],
        leakage_m5_per_n_s=c["leakage_m5_per_n_s"],
        damping_n_s_per_m=c["damping_n_s_per_m"],
        spring_n_per_m=c["spring_n_per_m"],
        rated_current_a=i_rated,
        spool_time_constant_s=c["spool_time_constant_ms"] * 1e-3,
        stroke_m=c["stroke_mm"] * 1e-3,
    )


def bench_plant(repeats: int = 5, params: HydraulicParams | None = None,
                sim_time_s: float = 2.0, dt_s: float = 1e-3) -> dict:
    """Median simulated-seconds per wall-second of Plant.step(..., dt_s).

    The profile (a 2 Hz sine of 30 % rated current plus a 50 N force, from
    mid-stroke) stays off the end stops, which is the costly path.
    """
    if params is None:
        params = testbed_params()
    n = round(sim_time_s / dt_s)
    amp = 0.3 * params.rated_current_a
    currents = [amp * math.sin(2.0 * math.pi * 2.0 * k * dt_s) for k in range(n)]
    plant = Plant(params, 0.5 * params.stroke_m)
    rates = []
    for _ in range(repeats):
        plant.reset(0.5 * params.stroke_m)
        step = plant.step
        t0 = time.perf_counter()
        for i in currents:
            step(i, 50.0, dt_s)
        wall = time.perf_counter() - t0
        rates.append(n * dt_s / wall)
    med = statistics.median(rates)
    return {
        "sim_s_per_wall_s": med,
        "us_per_step": 1e6 * dt_s / med,
        "substeps_per_step": plant.substeps_per_step,
        "dt_s": dt_s,
        "repeats": repeats,
        "min_sim_s_per_wall_s": min(rates),
    }


if __name__ == "__main__":
    for key, value in bench_plant().items():
        print(f"{key}: {value}")
