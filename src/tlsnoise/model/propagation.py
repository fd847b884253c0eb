"""The covariance of a weighted plane fit when the noise follows another model, and the stochastic
model's own estimation uncertainty (docs/method.md, step 11).

A plane fitted with the weights of the estimated model ``theta_hat`` (the Gauss-Helmert estimate
of :mod:`tlsnoise.adjustment.weighted`) has, when the noise really follows ``theta``, the covariance (the
sandwich of a generalised least-squares estimate with a working covariance; e.g. Koch 1999, Sec. 3.2)

    ``S(theta) = N A^T M_hat^-1 M(theta) M_hat^-1 A N``,

``N`` the constrained inverse of the normal matrix (``PlaneFit.cov_apriori``), ``A`` the design
rows ``(P, -1)``, ``M = B Q B^T`` the covariance of the misclosures, per scanning line.  At
``theta = theta_hat`` it is ``N`` itself.  Each channel's block is
``sigma^2 [(1 - R) I + R Gamma_H]`` (the corrected Eq. 7), so ``S`` is linear in ``sigma^2 (1 - R)`` and
``sigma^2 R`` given the matrices ``W_c = sum E_c^T E_c`` and ``F_c(H) = sum E_c^T Gamma_H E_c``
(``E_c = diag(B_c) M_hat^-1 A`` per line).  Both are sums over lags: ``F_c(H) = sum_tau
gamma_H(tau) K_cc(tau)`` with the lag-resolved ``K_cd(tau) = sum_(|i - j| = tau) E_c,i E_d,j^T``
(summed over the lines), computed once by FFT cross-correlations of ``E`` on each line's time grid
(gaps are zeros).  Thousands of draws of ``theta`` then cost one small matrix product each, and
``S`` is exact for every ``H`` (no grid).

:func:`parameter_distribution` reads the estimation covariance of a model (``model.json``'s
``estimation``: the inverse Fisher information of the source fit, by the delta method); the
deformation test (:mod:`tlsnoise.adjustment.deformation`) draws models from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..geometry.ghm import PlaneFit, condition_rows
from ..noise.acvf import fgn_acvf
from ..observations import CHANNELS
from .across import AcrossLineMoments
from .observation import LineBlockCovariance
from .stochastic import H_MAX, StochasticModel

__all__ = [
    "FitSensitivity",
    "ParameterDistribution",
    "across_channel_term",
    "across_cross_term",
    "continuous_covariance",
    "fit_covariance",
    "influence",
    "parameter_distribution",
]

ACROSS_CHUNK = 64  # draws per batch of the across-line sum (its lags times the draws in memory)


def influence(fit: PlaneFit, observations, columns, rows, model: StochasticModel):
    """``B`` ``(m, 3)``, ``G = M_hat^-1 A`` ``(m, 4)`` and the per-line covariance of a fit made with
    ``model``'s weights: the rows ``E_c = diag(B_c) G`` of the estimate's influence, per channel."""
    lt = np.asarray(observations, float) + fit.residuals
    P, B = condition_rows("polar", lt, fit.normal)
    A = np.hstack([P, -np.ones((P.shape[0], 1))])
    cov = LineBlockCovariance(model, columns, rows)
    return B, cov.solve_M(B, A), cov


def across_channel_term(model: StochasticModel, c: str, mom: AcrossLineMoments) -> NDArray[np.float64]:
    """Channel ``c``'s across-line sum ``sigma^2 R sum gamma_H K_cc`` (:mod:`tlsnoise.model.across`)."""
    ch = model.channels[c]
    if ch.R == 0.0:
        return np.zeros((4, 4))
    if ch.fn_model != "fgn":
        raise TlsnoiseError(
            f"the continuous time model needs the fGn flicker model, not {ch.fn_model!r} ({c})", field="model"
        )
    k = CHANNELS.index(c)
    return ch.sigma**2 * ch.R * mom.fgn_sum(k, k, min(float(ch.H), H_MAX))


def across_cross_term(model: StochasticModel, mom: AcrossLineMoments) -> NDArray[np.float64]:
    """The phi/lam flicker cross term across lines: ``rho sigma_phi sigma_lam sqrt(R_phi R_lam)``
    times ``sum gamma_Hx (K + K^T)``."""
    p, q = model.channels["phi"], model.channels["lam"]
    if model.rho == 0.0 or p.R == 0.0 or q.R == 0.0:
        return np.zeros((4, 4))
    Hx = min(0.5 * ((p.H or 0.5) + (q.H or 0.5)), H_MAX)
    X = mom.fgn_sum(1, 2, Hx)
    return model.rho * p.sigma * q.sigma * np.sqrt(p.R * q.R) * (X + X.T)


def _surface_inner(
    G: NDArray[np.float64], columns, rows, model: StochasticModel, steps
) -> NDArray[np.float64]:
    """``G^T C_h G`` (``G = M^-1 A`` per point): the surface's Gaussian covariance between the cells
    on the distance ``|dc u_c + dr u_r|`` of the grid's mean steps ``steps`` ``(2, 3)``; stationary
    on the grid, so one two-dimensional FFT of ``G`` over (line, row), no ``m x m`` matrix."""
    c0 = np.asarray(columns) - np.min(columns)
    r0 = np.asarray(rows) - np.min(rows)
    L, n = int(c0.max()) + 1, int(r0.max()) + 1
    shape = (2 * L, 2 * n)
    Gg = np.zeros((L, n, 4))
    Gg[c0, r0] = G
    F = np.fft.rfft2(Gg, s=shape, axes=(0, 1))
    K = np.fft.irfft2(np.conj(F)[..., :, None] * F[..., None, :], s=shape, axes=(0, 1))  # (2L, 2n, 4, 4)
    dc = np.fft.fftfreq(shape[0], 1.0 / shape[0])
    dr = np.fft.fftfreq(shape[1], 1.0 / shape[1])
    D = dc[:, None, None] * steps[0] + dr[None, :, None] * steps[1]
    C = model.surface.sigma**2 * np.exp(-0.5 * np.sum(D * D, axis=-1) / model.surface.length**2)
    X = np.tensordot(C, K, axes=([0, 1], [0, 1]))
    return 0.5 * (X + X.T)


def _across_inner(B, G, columns, rows, model: StochasticModel) -> NDArray[np.float64]:
    """The across-line sum ``X`` of the continuous time model (:mod:`tlsnoise.model.across`)."""
    E = B[:, :, None] * G[:, None, :]
    mom = AcrossLineMoments.build(E, columns, rows, float(model.time.samples_per_line))
    return sum(across_channel_term(model, c, mom) for c in CHANNELS) + across_cross_term(model, mom)


def fit_covariance(
    fit: PlaneFit,
    observations,
    columns,
    rows,
    model: StochasticModel,
    steps: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The covariance of a fit's ``(n, d)`` beyond the per-line model: ``N + N X N`` with ``N`` the
    per-line covariance, ``X`` the across-line sum under the continuous time model and, with the
    grid's mean ``steps``, the surface term ``G^T C_h G`` (both from the same influence rows)."""
    N = fit.N_lines
    if not model.time.continuous and (steps is None or model.surface is None):
        return N
    B, G, _ = influence(fit, observations, columns, rows, model)
    X = np.zeros((4, 4))
    if model.time.continuous:
        X += _across_inner(B, G, columns, rows, model)
    if steps is not None and model.surface is not None:
        X += _surface_inner(G, columns, rows, model, steps)
    return N + N @ X @ N


def surface_covariance(
    fit: PlaneFit, observations, columns, rows, model: StochasticModel, steps: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The covariance a repeatable surface adds to a fit's ``(n, d)``: ``N G^T C_h G N``
    (:func:`_surface_inner`); zero without a surface."""
    if model.surface is None:
        return np.zeros((4, 4))
    _, G, _ = influence(fit, observations, columns, rows, model)
    N = fit.N_lines
    return N @ _surface_inner(G, columns, rows, model, steps) @ N


def continuous_covariance(
    fit: PlaneFit, observations, columns, rows, model: StochasticModel
) -> NDArray[np.float64]:
    """The covariance of a fit's ``(n, d)`` under the continuous time model: ``N + N X N``
    (:func:`fit_covariance` without a surface)."""
    B, G, _ = influence(fit, observations, columns, rows, model)
    N = fit.N_lines
    return N + N @ _across_inner(B, G, columns, rows, model) @ N


H_MIN = 0.01  # the fGn exponents drawn stay in [H_MIN, H_MAX]


@dataclass(frozen=True)
class ParameterDistribution:
    """Normal approximation of the estimate of a model's parameters.

    ``names`` like ``"r.sigma"``, ``"r.R"``, ``"r.H"``; ``mean`` the model's values; ``cov`` their
    covariance; ``origin`` "estimation covariance" (the joint covariance in the model file) or
    "standard errors" (independent parameters, for files without it).  ``df``: a model estimated
    from few lines (``estimation.small_sample``, fewer than 10): multivariate t with ``df = G - 1``
    degrees of freedom instead of the normal, the small-sample analogue of the cluster-robust
    covariance.
    """

    names: tuple[str, ...]
    mean: NDArray[np.float64]
    cov: NDArray[np.float64]
    origin: str
    df: int | None = None

    def se(self, name: str) -> float:
        """The standard error of parameter ``name``."""
        i = self.names.index(name)
        return float(np.sqrt(max(self.cov[i, i], 0.0)))

    def sample(self, size: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``(size, k)`` draws, clipped to the admissible values (``sigma > 0``, ``0 <= R <= 1``,
        ``H_MIN <= H <= H_MAX``)."""
        ev, V = np.linalg.eigh(0.5 * (self.cov + self.cov.T))
        root = V * np.sqrt(np.clip(ev, 0.0, None))
        z = rng.standard_normal((size, self.mean.size))
        if self.df is not None:  # multivariate t: z scaled by sqrt(df / chi2_df) per draw
            z *= np.sqrt(self.df / rng.chisquare(self.df, size))[:, None]
        x = self.mean + z @ root.T
        for i, n in enumerate(self.names):
            par = n.split(".")[1]
            if par == "sigma":
                x[:, i] = np.maximum(x[:, i], 1e-3 * self.mean[i])
            elif par == "R":
                x[:, i] = np.clip(x[:, i], 0.0, 1.0)
            else:
                x[:, i] = np.clip(x[:, i], H_MIN, H_MAX)
        return x


def parameter_distribution(model: StochasticModel) -> ParameterDistribution | None:
    """The estimation distribution of ``model``'s parameters, or ``None`` when it has none (every
    parameter is a prior, or the file predates the estimation covariance and gives no standard
    errors)."""
    est = model.meta.get("estimation")
    df = None
    if est and est.get("names"):
        names = tuple(est["names"])
        cov = np.asarray(est["cov"], float).reshape(len(names), len(names))
        origin = "estimation covariance"
        G = (est.get("small_sample") or {}).get("n_clusters")
        if G is not None and int(G) > 1:
            df = int(G) - 1
            origin = f"estimation covariance, multivariate t with {df} degrees of freedom (few lines)"
    else:
        se = model.meta.get("se") or {}
        names, var = [], []
        for c in CHANNELS:
            for par in ("sigma", "R", "H"):
                v = (se.get(c) or {}).get(par)
                if v is not None and np.isfinite(v) and v > 0:
                    names.append(f"{c}.{par}")
                    var.append(float(v) ** 2)
        if not names:
            return None
        names, cov, origin = tuple(names), np.diag(var), "standard errors"
    mean = np.array([_value(model, n) for n in names])
    if not np.all(np.isfinite(cov)) or not np.all(np.isfinite(mean)):
        return None
    return ParameterDistribution(names, mean, cov, origin, df)


def _value(model: StochasticModel, name: str) -> float:
    c, par = name.split(".")
    v = getattr(model.channels[c], par)
    if v is None:
        raise TlsnoiseError(f"the model's {c} channel has no {par}", field="estimation")
    return float(v)


class FitSensitivity:
    """``S(theta)``: the covariance of the ``(n, d)`` of a fit made with ``model``'s weights when the
    noise follows other values of the parameters in ``names`` (see the module docstring).

    Parameters
    ----------
    fit
        The fit with the fully populated covariance of ``model`` (its ``cov_apriori`` is ``N``).
    observations
        ``(m, 3)`` polar observations of the fit, sorted by line, then row.
    columns, rows
        Line and row of each observation.
    model
        The model whose weights the fit used (``theta_hat``).
    distribution
        The parameters that vary (channels without any are held at ``model``'s values).
    """

    def __init__(
        self,
        fit: PlaneFit,
        observations: NDArray[np.float64],
        columns: NDArray[np.int64],
        rows: NDArray[np.int64],
        model: StochasticModel,
        distribution: ParameterDistribution | None,
    ) -> None:
        B, G, cov = influence(fit, observations, columns, rows, model)
        self.N = fit.N_lines
        self.model = model
        self.names = distribution.names if distribution is not None else ()
        varying = {n.split(".")[0] for n in self.names}
        span = cov.blocks.shape[-1]
        self.span = span
        # K[(c, d)][tau] = sum over lines of sum_(|i - j| = tau) E_c,i E_d,j^T, by FFT on each line's
        # time grid (rows; a missing row is a zero)
        pairs = [(0, 0), (1, 1), (2, 2), (1, 2)]
        K = {cd: np.zeros((span, 4, 4)) for cd in pairs}
        for s in cov.slices:
            r = rows[s] - rows[s].min()
            n = int(r.max()) + 1
            nfft = 1 << int(np.ceil(np.log2(2 * n)))
            F = []
            for c in range(3):
                Et = np.zeros((n, 4))
                Et[r] = B[s, c, None] * G[s]
                F.append(np.fft.rfft(Et, nfft, axis=0))
            for c, d in pairs:
                X = np.fft.irfft(np.conj(F[c])[:, :, None] * F[d][:, None, :], nfft, axis=0)[:n]
                Y = (
                    X
                    if c == d
                    else np.fft.irfft(np.conj(F[d])[:, :, None] * F[c][:, None, :], nfft, axis=0)[:n]
                )
                Kl = X + np.swapaxes(Y, 1, 2)  # X_cd(tau) + X_dc(tau)^T
                Kl[0] = X[0]
                K[(c, d)][:n] += Kl
        self.K = K
        # the continuous time model: the across-line moments of the same rows (model.across)
        self.across = None
        if model.time.continuous:
            E = B[:, :, None] * G[:, None, :]
            self.across = AcrossLineMoments.build(E, columns, rows, float(model.time.samples_per_line))
            self.fixed_across = np.zeros((4, 4))
            if model.rho != 0.0:
                self.fixed_across += across_cross_term(model, self.across)

        def quad(c: int, d: int, acvf: NDArray[np.float64]) -> NDArray[np.float64]:
            q = np.tensordot(acvf[:span], K[(min(c, d), max(c, d))], axes=(0, 0))
            return q if c <= d else q.T

        # the blocks that do not vary: channels without varying parameters and the phi/lam cross
        self.fixed = np.zeros((4, 4))
        if np.any(cov.blocks[1, 2] != 0.0):
            q = quad(1, 2, cov.blocks[1, 2])
            self.fixed += q + q.T
        self.varying: list[str] = []
        for k, c in enumerate(CHANNELS):
            ch = model.channels[c]
            if c not in varying:
                self.fixed += quad(k, k, cov.blocks[k, k])
                continue
            if ch.fn_model != "fgn":
                raise TlsnoiseError(
                    f"the {c} channel's uncertainty needs the fGn model, not {ch.fn_model!r}", field="model"
                )
            self.varying.append(c)

    def covariance(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """``S(theta)`` for one ``(k,)`` or many ``(b, k)`` vectors of the parameters in ``names``."""
        v = np.atleast_2d(np.asarray(values, float))
        inner = np.broadcast_to(self.fixed, (v.shape[0], 4, 4)).copy()
        tau = np.arange(self.span)
        for c in self.varying:
            ch = self.model.channels[c]
            k = CHANNELS.index(c)

            def get(par: str, default: float, c: str = c) -> NDArray[np.float64]:
                n = f"{c}.{par}"
                return v[:, self.names.index(n)] if n in self.names else np.full(v.shape[0], default)

            s2 = get("sigma", ch.sigma) ** 2
            R = get("R", ch.R)
            H = np.clip(get("H", min(ch.H, H_MAX)), H_MIN, H_MAX)
            Kc = self.K[(k, k)].reshape(self.span, 16)
            gam = fgn_acvf(H[:, None], tau[None, :])  # (b, span)
            F = (gam @ Kc).reshape(-1, 4, 4)
            inner += (s2 * (1.0 - R))[:, None, None] * Kc[0].reshape(4, 4) + (s2 * R)[:, None, None] * F
            if self.across is not None:
                for a in range(0, v.shape[0], ACROSS_CHUNK):
                    sl = slice(a, a + ACROSS_CHUNK)
                    inner[sl] += (s2[sl] * R[sl])[:, None, None] * self.across.fgn_sum(k, k, H[sl])
        if self.across is not None:
            inner += self.fixed_across
            for c in CHANNELS:
                if c not in self.varying:
                    inner += across_channel_term(self.model, c, self.across)
        out = self.N @ inner @ self.N
        return out[0] if np.ndim(values) == 1 else out
