"""NEES and its correlated band on synthetic series with known answers."""

import re

import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import consistency


def ar1(rng: np.random.Generator, phi: float, shape: tuple[int, ...]) -> np.ndarray:
    """AR(1) series along axis 0, ``x_k = φ x_{k-1} + sqrt(1 - φ²) w_k``: unit variance,
    ``ρ_k = φ^k``, started in its stationary distribution."""
    x = np.empty(shape)
    x[0] = rng.normal(size=shape[1:])
    noise = np.sqrt(1 - phi**2) * rng.normal(size=shape)
    for k in range(1, shape[0]):
        x[k] = phi * x[k - 1] + noise[k]
    return x


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.9, 0.98])
def test_effective_sample_size_of_an_ar1_series(phi):
    """``N_eff = N (1 - φ) / (1 + φ)`` for an AR(1) series (τ = (1 + φ)/(1 - φ))."""
    n = 50_000
    series = ar1(np.random.default_rng(7), phi, (n,))
    expected = n * (1 - phi) / (1 + phi)
    assert consistency.effective_sample_size(series) == pytest.approx(expected, rel=0.1)
    rho = consistency.autocorrelation(series)
    assert rho[0] == 1.0 and rho[1] == pytest.approx(phi, abs=0.02)


def test_the_correlated_band_covers_a_consistent_filter_the_independent_one_does_not():
    """Errors AR(1) in time (φ = 0.98, τ ≈ 50 samples like a 100 Hz filter's) with the true
    covariance: the correlated band holds the ANEES in about 95 % of the runs, the band for
    independent samples in far fewer."""
    rng = np.random.default_rng(3)
    runs, n, dof, sigma_m = 200, 2000, 3, 0.01
    cov = np.broadcast_to(sigma_m**2 * np.eye(dof), (n, dof, dof))
    results = [consistency.nees(sigma_m * ar1(rng, 0.98, (n, dof)), cov) for _ in range(runs)]
    coverage = np.mean([r.consistent for r in results])
    coverage_if_independent = np.mean([r.consistent_if_independent for r in results])
    assert 0.88 <= coverage <= 1.0
    assert coverage_if_independent < 0.4
    # NEES of an AR(1) Gaussian error has ρ_k = φ^2k: N_eff ≈ N (1 - φ²) / (1 + φ²)
    n_eff = np.median([r.effective_samples for r in results])
    assert n_eff == pytest.approx(n * (1 - 0.98**2) / (1 + 0.98**2), rel=0.25)
    assert np.mean([r.mean for r in results]) == pytest.approx(dof, rel=0.05)


@pytest.mark.parametrize(("scale", "verdict"), [(1.0, True), (1 / 3, False), (3.0, False)])
def test_a_filter_3x_over_or_under_confident_is_flagged(scale, verdict):
    """Reported covariance = true covariance × scale: 1/3 is over-confident (ANEES ≈ 3 d),
    3 pessimistic (ANEES ≈ d / 3), on correlated errors."""
    rng = np.random.default_rng(11)
    n, dof = 3000, 6
    a = rng.normal(size=(dof, dof))
    true_cov = a @ a.T + 0.5 * np.eye(dof)
    errors = ar1(rng, 0.95, (n, dof)) @ np.linalg.cholesky(true_cov).T
    result = consistency.nees(errors, np.broadcast_to(scale * true_cov, (n, dof, dof)))
    assert result.mean == pytest.approx(dof / scale, rel=0.15)
    assert result.consistent is verdict
    assert result.correlated_lower < dof < result.correlated_upper
    assert result.effective_samples < n / 10  # the correlation is seen


def test_band_with_every_sample_independent_is_the_classical_one():
    rng = np.random.default_rng(5)
    n, dof = 4000, 3
    result = consistency.nees(rng.normal(size=(n, dof)), np.broadcast_to(np.eye(dof),
                                                                         (n, dof, dof)))
    assert result.effective_samples == pytest.approx(n, rel=0.1)
    assert result.correlated_lower == pytest.approx(result.lower, rel=0.01)
    assert result.correlated_upper == pytest.approx(result.upper, rel=0.01)
    # the band of N_eff samples is the χ² band of the mean over N_eff: 3 ± 1.96 sqrt(6 / N_eff)
    lower, upper = consistency.nees_band(3, 100.0)
    assert lower == pytest.approx(3 - 1.96 * np.sqrt(6 / 100), abs=0.03)
    assert upper == pytest.approx(3 + 1.96 * np.sqrt(6 / 100), abs=0.03)


def test_bad_series():
    with pytest.raises(InvalidParameter, match=re.escape(
            "autocorrelation: expected a finite (N,) series with N >= 2, got shape (1,)")):
        consistency.autocorrelation([1.0])
    with pytest.raises(InvalidParameter, match="of a constant series is undefined"):
        consistency.effective_sample_size(np.ones(10))
    with pytest.raises(InvalidParameter, match=re.escape(
            "errors: shape (1, 3), expected (N, D) with N >= 2")):
        consistency.nees(np.zeros((1, 3)), np.eye(3)[None])
    # a constant NEES series (correlation undefined) counts its samples as independent
    constant = consistency.nees(np.ones((5, 3)), np.broadcast_to(np.eye(3), (5, 3, 3)))
    assert constant.effective_samples == 5 and constant.mean == 3.0
