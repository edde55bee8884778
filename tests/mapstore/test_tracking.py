"""Particle filters: the paper's steps as written, the robust filter's gating, resampling and re-initialisation."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapstore.settings import CoreSettings, FilterMode
from services.mapstore.synthetic import TABLE1_TRUE, BleedNoise
from services.mapstore.tracking import (
    ParticleBank,
    effective_sample_size,
    gaussian_reweight,
    measurement_sigma,
    paper_weights,
    systematic_resample,
    weighted_mean_std,
)

TRUE = np.asarray(TABLE1_TRUE)


def run_filter(mode: FilterMode, z: np.ndarray, seed: int) -> np.ndarray:
    """Estimates after each of the measurements z (n, 3), one track at 1 m depth."""
    bank = ParticleBank(CoreSettings(filter_mode=mode), np.random.default_rng(seed))
    slot = bank.add_measured(z[0], 1.0)
    out = [bank.mean[slot].copy()]
    for k in range(1, len(z)):
        bank.update(np.array([slot]), z[k : k + 1], np.array([1.0]))
        out.append(bank.mean[slot].copy())
    return np.asarray(out)


def axis_major(P: np.ndarray) -> np.ndarray:
    """(m, N, 3) particles, one row per particle, in the bank's (m, 3, N) layout."""
    return np.ascontiguousarray(P.transpose(0, 2, 1))


def test_paper_weights_are_normalised_inverse_distance() -> None:
    P = axis_major(np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 3.0, 0.0]]]))
    W = paper_weights(P, np.zeros((1, 3)))
    raw = np.array([1.0, 0.5, 0.25])
    np.testing.assert_allclose(W[0], raw / raw.sum())


def test_weighted_mean_std_per_axis() -> None:
    P = axis_major(np.array([[[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]]]))
    mean, std = weighted_mean_std(P, np.array([[0.5, 0.5]]))
    np.testing.assert_allclose(mean[0], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(std[0], [1.0, 0.0, 0.0])


def test_gaussian_reweight_gives_the_reweighted_particles_moments(rng: np.random.Generator) -> None:
    rows = rng.normal(size=(4, 300, 3)) * 0.03 + rng.uniform(0, 9, size=(4, 1, 3))  # map-frame metres
    P = axis_major(rows)
    W = rng.dirichlet(np.ones(300), size=4)
    z = rows.mean(axis=1) + 0.02
    sigma = np.array([0.01, 0.02, 0.05, 1e-4])  # the last one underflows every weighted particle
    w, mean, std = gaussian_reweight(W, P, z, sigma)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    expected = np.exp(-0.5 * ((rows[0] - z[0]) ** 2).sum(axis=1) / sigma[0] ** 2) * W[0]
    np.testing.assert_allclose(w[0], expected / expected.sum())
    want_mean, want_std = weighted_mean_std(P, w)
    np.testing.assert_allclose(mean, want_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(std, want_std, rtol=1e-9, atol=1e-12)
    # the bank's float32 particles: the same moments to 10 µm (a measurement's σ is at least a centimetre;
    # a filter collapsed onto one particle reads a std of about 1 µm instead of 0)
    w32, mean32, std32 = gaussian_reweight(W.astype(np.float32), P.astype(np.float32), z, sigma)
    assert w32.dtype == np.float32 and mean32.dtype == np.float64
    np.testing.assert_allclose(w32, w, atol=1e-5)
    np.testing.assert_allclose(mean32, want_mean, rtol=0, atol=1e-5)
    np.testing.assert_allclose(std32, want_std, rtol=0, atol=1e-5)


def test_systematic_resampling_copies_in_proportion_to_weight(rng: np.random.Generator) -> None:
    n = 1000
    P = axis_major(np.arange(2 * n * 3, dtype=np.float64).reshape(2, n, 3))
    W = np.zeros((2, n))
    W[0, [3, 7]] = [0.25, 0.75]
    W[1, :] = 1.0 / n
    out = systematic_resample(rng, P, W)
    firsts = out[0, 0]
    assert set(np.unique(firsts)) == {P[0, 0, 3], P[0, 0, 7]}
    assert abs(int(np.sum(firsts == P[0, 0, 7])) - 750) <= 1
    np.testing.assert_array_equal(out[0, 1:] - out[0, :1], np.ones((2, n)) * [[1.0], [2.0]])  # whole particles
    np.testing.assert_array_equal(np.sort(out[1, 0]), P[1, 0])  # uniform weights keep every particle once
    assert effective_sample_size(W)[1] == pytest.approx(n)


def test_measurement_sigma_grows_with_depth() -> None:
    s = measurement_sigma(np.array([0.5, 1.0, 3.0]), 0.01, 0.01)
    np.testing.assert_allclose(s, [0.0125, 0.02, 0.1])


def test_paper_filter_diffuses_without_resampling(seed: int) -> None:
    z = np.tile(TRUE, (11, 1))
    bank = ParticleBank(CoreSettings(filter_mode=FilterMode.PAPER), np.random.default_rng(seed))
    slot = bank.add_measured(z[0], 1.0)
    spread0 = bank.P[slot].std(axis=1)
    for k in range(1, 11):
        bank.update(np.array([slot]), z[k : k + 1], np.array([1.0]))
    # Σ0 = 0.05² per axis, added once at init and at each of 10 updates: √11 · 0.05 ≈ 0.166 m
    np.testing.assert_allclose(bank.P[slot].std(axis=1), np.sqrt(11) * 0.05, rtol=0.1)
    assert np.all(bank.P[slot].std(axis=1) > 2.5 * spread0)


def test_none_mode_reports_the_latest_measurement(seed: int) -> None:
    z = TRUE + BleedNoise.table1().sample(np.random.default_rng(seed), 5)
    est = run_filter(FilterMode.NONE, z, seed)
    np.testing.assert_allclose(est, z)


def test_robust_rejects_a_single_outlier(seed: int) -> None:
    bank = ParticleBank(CoreSettings(), np.random.default_rng(seed))
    slot = bank.add_measured(TRUE, 1.0)
    for _ in range(5):
        bank.update(np.array([slot]), TRUE[None], np.array([1.0]))
    before = bank.mean[slot].copy()
    out = bank.update(np.array([slot]), (TRUE + np.array([0.0, -0.5, 0.0]))[None], np.array([1.0]))
    assert not out.in_gate[0] and not out.reinit[0]
    assert np.linalg.norm(bank.mean[slot] - before) < 1e-9


def test_robust_reinitialises_on_agreeing_out_of_gate_measurements(seed: int) -> None:
    bank = ParticleBank(CoreSettings(), np.random.default_rng(seed))
    slot = bank.add_measured(TRUE, 1.0)
    for _ in range(5):
        bank.update(np.array([slot]), TRUE[None], np.array([1.0]))
    moved = TRUE + np.array([0.4, 0.0, 0.0])
    outlier = bank.update(np.array([slot]), (TRUE + np.array([0.0, -0.5, 0.0]))[None], np.array([1.0]))
    first = bank.update(np.array([slot]), moved[None], np.array([1.0]))
    second = bank.update(np.array([slot]), (moved + 0.005)[None], np.array([1.0]))
    third = bank.update(np.array([slot]), (moved - 0.005)[None], np.array([1.0]))
    # reinit_after = 3 agreeing out-of-gate measurements; the disagreeing outlier among them does not count
    assert not (outlier.reinit[0] or first.reinit[0] or second.reinit[0]) and third.reinit[0]
    assert np.linalg.norm(bank.mean[slot] - moved) < 0.02


def test_update_is_vectorised_over_slots_and_leaves_others_alone(seed: int) -> None:
    bank = ParticleBank(CoreSettings(particles=100), np.random.default_rng(seed), capacity=2)
    a = bank.add_measured(np.zeros(3), 1.0)
    b = bank.add_measured(np.ones(3), 1.0)
    c = bank.add_measured(np.full(3, 5.0), 1.0)  # grows the bank past its capacity
    untouched = bank.P[c].copy()
    bank.update(np.array([a, b]), np.array([[0.01, 0, 0], [1.0, 1.01, 1.0]]), np.array([1.0, 1.0]))
    assert np.linalg.norm(bank.mean[a] - [0.01, 0, 0]) < 0.03
    assert np.linalg.norm(bank.mean[b] - [1.0, 1.01, 1.0]) < 0.03
    np.testing.assert_array_equal(bank.P[c], untouched)


def test_robust_beats_raw_on_table1_noise() -> None:
    noise = BleedNoise.table1()
    raw_mae, rob_mae = [], []
    for seed in range(1, 13):
        z = TRUE + noise.sample(np.random.default_rng(seed), 30)
        robust = run_filter(FilterMode.ROBUST, z, seed)
        raw_mae.append(np.abs(z - TRUE).mean(axis=0))
        rob_mae.append(np.abs(robust - TRUE).mean(axis=0))
        # even a run that an outlier started ends on the object
        assert np.all(np.abs(robust[-1] - TRUE) < 0.05), f"seed {seed}: final estimate {robust[-1]}"
    raw_med, rob_med = np.median(raw_mae, axis=0), np.median(rob_mae, axis=0)
    assert np.all(rob_med < 0.25 * raw_med), f"robust median MAE {rob_med} vs raw {raw_med}"


def test_table1_noise_matches_the_papers_raw_column(seed: int) -> None:
    e = BleedNoise.table1().sample(np.random.default_rng(seed), 200_000)
    np.testing.assert_allclose(e.mean(axis=0), [0.07, -0.18, -0.02], atol=0.004)
    np.testing.assert_allclose(e.std(axis=0), [0.35, 0.24, 0.03], atol=0.004)


def test_reset_redraws_from_mean_and_std(seed: int) -> None:
    bank = ParticleBank(CoreSettings(particles=2000), np.random.default_rng(seed))
    slot = bank.add(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(bank.P[slot].mean(axis=1), [1.0, 2.0, 3.0], atol=0.02)
    np.testing.assert_allclose(bank.P[slot].std(axis=1), [0.1, 0.2, 0.3], rtol=0.08)
