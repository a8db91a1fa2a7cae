"""Encoder model (hil/plant/encoder.py)."""

from __future__ import annotations

import random

import numpy as np
import pytest

from rtctl.hil.plant.encoder import Encoder
from rtctl.core.params import EncoderParams

RES = 1e-5   # 0.01 mm, configs/testbed.yaml


def test_counts_round_to_nearest() -> None:
    enc = Encoder(EncoderParams(resolution_m=RES))
    assert enc.counts(0.03) == 3000                # exact multiple despite binary rounding
    assert enc.counts(0.075) == 7500
    assert enc.counts(0.0300049) == 3000
    assert enc.counts(0.0300051) == 3001
    assert enc.counts(0.0299951) == 3000
    assert enc.counts(-0.0000051) == -1
    assert enc.counts(0.0) == 0
    assert isinstance(enc.counts(0.01), int)
    assert 3000 * RES == pytest.approx(0.03, abs=1e-15)


def test_quantisation_error_bounded_and_zero_mean() -> None:
    enc = Encoder(EncoderParams(resolution_m=RES))
    rng = random.Random(1)
    errs = []
    for _ in range(20000):
        x = rng.uniform(0.0, 0.075)
        y = enc.sample(x)
        c = enc.last_counts
        assert y == c * RES
        errs.append(y - x)
    errs = np.array(errs)
    assert np.max(np.abs(errs)) <= 0.5 * RES * (1 + 1e-9)
    assert abs(np.mean(errs)) < 0.02 * RES
    assert np.std(errs) == pytest.approx(RES / np.sqrt(12.0), rel=0.03)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_delay_by_whole_samples(delay: int) -> None:
    enc = Encoder(EncoderParams(resolution_m=RES, delay_samples=delay))
    xs = [0.01 + 1e-4 * k for k in range(20)]
    out = [enc.sample_counts(x) for x in xs]
    for k, c in enumerate(out):
        # Before delay samples exist the first reading is repeated.
        assert c == enc.counts(xs[max(k - delay, 0)])
    assert enc.delay_samples == delay
    enc.reset()                                    # reset clears the delay line
    assert enc.sample_counts(0.05) == 5000


def test_noise_std_and_determinism() -> None:
    sigma = 5.0 * RES
    p = EncoderParams(resolution_m=RES, noise_std_m=sigma, seed=4)
    enc = Encoder(p)
    y = np.array([enc.sample(0.02) for _ in range(20000)])
    assert np.std(y - 0.02) == pytest.approx(np.sqrt(sigma ** 2 + RES ** 2 / 12.0), rel=0.04)
    assert abs(np.mean(y - 0.02)) < 0.1 * sigma
    counts = y / RES
    assert np.allclose(counts, np.round(counts), atol=1e-6)   # readings stay on the count grid
    same = Encoder(p)
    assert all(same.sample(0.02) == v for v in y[:500])
    enc.reset()
    assert all(enc.sample(0.02) == v for v in y[:500])
    other = Encoder(EncoderParams(resolution_m=RES, noise_std_m=sigma, seed=5))
    assert any(other.sample(0.02) != v for v in y[:500])


def test_no_noise_is_noise_free() -> None:
    enc = Encoder(EncoderParams(resolution_m=RES))
    assert {enc.sample_counts(0.0123456) for _ in range(100)} == {1235}


def test_rejects_bad_params() -> None:
    with pytest.raises(ValueError):
        Encoder(EncoderParams(resolution_m=0.0))
    with pytest.raises(ValueError):
        Encoder(EncoderParams(resolution_m=RES, delay_samples=-1))
