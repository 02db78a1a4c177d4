"""Filter consistency: NEES and a band that accounts for the correlation of its samples.

For a consistent estimator the error ``e_k = truth_k - estimate_k`` is ``N(0, P_k)``, so the
normalised estimation error squared ``ε_k = e_kᵀ P_k⁻¹ e_k`` is ``χ²(d)``: mean ``d``,
variance ``2d`` (Bar-Shalom, Li & Kirubarajan 2001, §5.4.2). The classical band for the
average ``ε̄ = (1/N) Σ ε_k`` takes the N samples as independent, ``N ε̄ ~ χ²(N d)``. A filter
run at 100 Hz makes errors that persist for seconds, so its ε_k are strongly correlated and
that band is far too narrow: it flags good filters inconsistent by chance.

**The correlated band.** With ``ρ_k`` the autocorrelation of the ε series at lag k,
``Cov(ε_i, ε_{i+k}) = 2d ρ_k`` and::

    Var(ε̄) = (2d / N) [1 + 2 Σ_{k=1}^{N-1} (1 - k/N) ρ_k] ≈ 2d τ / N,   τ = 1 + 2 Σ_{k≥1} ρ_k

(τ, the integrated autocorrelation time, in samples). ``N_eff = N / τ`` independent
samples give the mean the same variance. Taking ``N_eff ε̄ ~ χ²(N_eff d)`` matches its mean
(``N_eff d``) and variance (``2 N_eff d``), Satterthwaite's two-moment approximation, so
the two-sided band at confidence ``1 - α`` is::

    [χ²_{α/2}(N_eff d), χ²_{1-α/2}(N_eff d)] / N_eff

which is the classical band when ``N_eff = N``. τ is estimated with Geyer's initial
monotone sequence (Geyer, Statistical Science 1992, §3.3): the sums of adjacent
autocorrelations ``Γ_m = ρ_{2m} + ρ_{2m+1}`` (``ρ_0 = 1``) are positive and decreasing
for a reversible process, so the sum stops at the first ``Γ_m <= 0`` and each ``Γ_m`` is
cut to the smallest before it; ``τ = -1 + 2 Σ_m Γ_m``. This avoids summing the noise of
the long lags, where the estimated ρ_k wander about zero. τ below 1 (anti-correlation) is
not credited: ``N_eff <= N``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.errors import InvalidParameter
from graph_estimation.numerics.stats import chi2_quantile


@dataclass(frozen=True)
class NeesResult:
    """Average NEES and its consistency bands (module docstring).

    Attributes:
        mean: average NEES (ANEES), ``ε̄``.
        dof: dimension d of the error.
        per_sample: ``ε_k``, (N,).
        lower: lower bound of the band for ``mean`` if the samples were independent.
        upper: upper bound of that band.
        effective_samples: ``N_eff = N / τ`` from the autocorrelation of ``per_sample``.
        correlated_lower: lower bound of the band over ``N_eff`` samples.
        correlated_upper: its upper bound.
    """

    mean: float
    dof: int
    per_sample: np.ndarray
    lower: float
    upper: float
    effective_samples: float
    correlated_lower: float
    correlated_upper: float

    @property
    def consistent(self) -> bool:
        """Whether the average NEES lies within the correlated band.

        Above it: over-confident covariances; below it: pessimistic ones.
        """
        return self.correlated_lower <= self.mean <= self.correlated_upper

    @property
    def consistent_if_independent(self) -> bool:
        """Whether the average NEES lies within the independent-samples band."""
        return self.lower <= self.mean <= self.upper


def autocorrelation(series: npt.ArrayLike) -> np.ndarray:
    """Sample autocorrelation ``ρ_k = γ_k / γ_0`` of a series, k = 0 … N-1, (N,).

    ``γ_k = (1/N) Σ_{i<N-k} (x_i - x̄)(x_{i+k} - x̄)`` (the biased estimator, positive
    semi-definite), computed by FFT.

    Raises:
        InvalidParameter: not a 1-D series of at least 2 finite samples, or a constant one.
    """
    x = np.asarray(series, dtype=float)
    if x.ndim != 1 or x.size < 2 or not np.isfinite(x).all():
        raise InvalidParameter(f"autocorrelation: expected a finite (N,) series with N >= 2, "
                               f"got shape {x.shape}")
    centred = x - x.mean()
    size = 1 << int(2 * x.size - 1).bit_length()  # zero padding: no circular wrap
    spectrum = np.fft.rfft(centred, size)
    gamma = np.fft.irfft(spectrum * np.conj(spectrum), size)[: x.size] / x.size
    if not gamma[0] > 0:
        raise InvalidParameter("autocorrelation of a constant series is undefined")
    return np.asarray(gamma / gamma[0])


def integrated_autocorrelation_time(series: npt.ArrayLike) -> float:
    """``τ = 1 + 2 Σ ρ_k`` [samples] by Geyer's initial monotone sequence, at least 1.

    Raises:
        InvalidParameter: as :func:`autocorrelation`.
    """
    rho = autocorrelation(series)
    pairs = rho[: 2 * (rho.size // 2)].reshape(-1, 2).sum(axis=1)  # Γ_m = ρ_2m + ρ_2m+1
    positive = np.flatnonzero(pairs <= 0.0)
    initial = pairs[: positive[0]] if positive.size else pairs
    monotone = np.minimum.accumulate(initial)
    return max(float(-1.0 + 2.0 * monotone.sum()), 1.0)


def effective_sample_size(series: npt.ArrayLike) -> float:
    """``N_eff = N / τ``, the number of independent samples worth as much, in [1, N].

    Raises:
        InvalidParameter: as :func:`autocorrelation`.
    """
    n = np.asarray(series).size
    return float(n / integrated_autocorrelation_time(series))


def nees_band(dof: int, count: float, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average NEES of ``count`` independent samples of dimension ``dof``.

    ``count · ANEES ~ χ²(count · dof)`` (:func:`chi2_quantile`: within 1 % for
    k = count · dof in the tens; its lower bound reads low for small k, 2.5 % at k = 6);
    ``count`` may be an effective (non-integer) number of samples.
    """
    if not (dof >= 1 and count > 0):
        raise InvalidParameter(f"NEES band: dof = {dof}, count = {count}, expected >= 1, > 0")
    k = dof * count
    tail = (1.0 - confidence) / 2
    return chi2_quantile(tail, k) / count, chi2_quantile(1.0 - tail, k) / count


def nees(errors: npt.ArrayLike, covariances: npt.ArrayLike,
         confidence: float = 0.95) -> NeesResult:
    """Normalised estimation error squared ``ε_k = e_kᵀ P_k⁻¹ e_k``, its average and bands.

    Args:
        errors: ``e_k = truth - estimate`` in the covariance's coordinates, (N, D), N >= 2
            (for poses use :func:`graph_estimation.evaluation.metrics.pose_errors`,
            matching the estimators' ``[δθ, δp]``).
        covariances: ``P_k``, (N, D, D), symmetric positive definite.
        confidence: of the consistency bands.

    Returns:
        The average, the independent-samples band and the band over ``N_eff`` samples (a
        constant ε series, whose correlation is undefined, counts its N samples).

    Raises:
        InvalidParameter: mismatched shapes, fewer than 2 samples, or a covariance that
            is not positive definite.
    """
    e = np.asarray(errors, dtype=float)
    cov = np.asarray(covariances, dtype=float)
    if e.ndim != 2 or e.shape[0] < 2:
        raise InvalidParameter(f"errors: shape {e.shape}, expected (N, D) with N >= 2")
    count, dof = e.shape
    if cov.shape != (count, dof, dof):
        raise InvalidParameter(f"covariances: shape {cov.shape}, expected "
                               f"({count}, {dof}, {dof})")
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise InvalidParameter("a covariance is not positive definite") from None
    whitened = np.linalg.solve(chol, e[..., None])[..., 0]
    per_sample = np.sum(whitened**2, axis=1)
    lower, upper = nees_band(dof, count, confidence)
    constant = np.ptp(per_sample) <= 1e-12 * max(float(np.abs(per_sample).max()), 1e-300)
    n_eff = float(count) if constant else effective_sample_size(per_sample)
    correlated_lower, correlated_upper = nees_band(dof, n_eff, confidence)
    return NeesResult(mean=float(per_sample.mean()), dof=dof, per_sample=per_sample,
                      lower=lower, upper=upper, effective_samples=n_eff,
                      correlated_lower=correlated_lower, correlated_upper=correlated_upper)
