"""The misclosures' likelihood: every segment's exact expected periodogram (its Jacobians'
modulation, its gaps, :mod:`~tlsnoise.noise.sources.modulation`), the Whittle form of ``-2 log L``
with the segments' means, its Fisher information and per-line scores, and the bounded Fisher
scoring that maximises it.

``-2 log L = sum_rows 2 u_row [log E_row + I_row / E_row]`` (up to a constant), with ``u = 1`` at the
frequencies ``k >= 1`` of every segment (a complex ordinate: ``I / E`` about Exp(1)) and ``u = 1/2`` at
``k = 0``, the segment's mean (a real ordinate: ``I / E`` about chi-square(1)), or ``u = 0`` there when
the means are left out (lines not independent, :mod:`~tlsnoise.noise.sources.across`).  The plane
fitted to the same points takes a level and a slope across the lines of each target out of the
means: their expectation carries the factor ``1 - h`` of the leverage of each line in that fit
(:func:`mean_leverage`).  Without the means this is the debiased Whittle likelihood of Sykulski et
al. (2019) for modulated series.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from ..acvf import fgn_acvf, fgn_acvf_dH
from .data import SourceData
from .modulation import Design, _xcorr_many, pair_coefficients
from .params import ANGLE_MAX, B_RANGE, H_HI, H_LO, IDX, KAPPA_RANGE, NAMES, RHO_MAX, TWO_PI

P = len(NAMES)


def mean_leverage(data: SourceData) -> NDArray[np.float64]:
    """Leverage ``h`` of every segment's mean in a fit of a level and a slope across the lines of its
    target (the plane's share of the means): ``1/L + (col - mean)^2 / sum (col - mean)^2``."""
    h = np.zeros(data.lengths.size)
    for t in np.unique(data.target):
        j = np.flatnonzero(data.target == t)
        c = data.col[j].astype(float)
        dc = c - c.mean()
        ss = float(dc @ dc)
        h[j] = 1.0 / j.size + (dc * dc / ss if ss > 0 else 0.0)
    return np.clip(h, 0.0, 0.9)


@lru_cache(maxsize=4096)
def coherence_limit(h1: float, h2: float) -> float:
    """Largest ``|rho|`` for which the flicker cross spectrum ``rho f_Hx`` (``Hx`` the mean of the two
    H) keeps the two angles' flicker spectral matrix positive semi-definite at every frequency:
    ``min_w sqrt(f_H1 f_H2) / f_Hx`` of the unit fGn densities (1 when ``H1 = H2``)."""
    from ..spectra import fgn_sd

    if abs(h1 - h2) < 1e-12:
        return 1.0
    w = np.geomspace(1e-7, math.pi, 200)
    hx = 0.5 * (h1 + h2)
    f1, f2, fx = (fgn_sd(w, np.full(1, h)).ravel() for h in (h1, h2, hx))
    return float(min(1.0, np.min(np.sqrt(f1 * f2) / fx)))


def rho_bound(theta: NDArray[np.float64]) -> float:
    """``|c_x|`` allowed at ``theta``: :data:`RHO_MAX` times the coherence limit times
    ``sqrt(c_phi c_lam)``."""
    cp, cl = max(theta[IDX["c_phi"]], 0.0), max(theta[IDX["c_lam"]], 0.0)
    lim = coherence_limit(round(float(theta[IDX["H_phi"]]), 6), round(float(theta[IDX["H_lam"]]), 6))
    return RHO_MAX * lim * math.sqrt(cp * cl)


def project(theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """``theta`` clipped to the parameter box: variances >= 0, an angle's sigma at most
    :data:`~tlsnoise.noise.sources.params.ANGLE_MAX`, H in [H_LO, H_HI], ``c_x`` within the coherence
    limit, ``kappa`` and ``b`` in their ranges."""
    t = theta.copy()
    for s in ("r", "phi", "lam"):
        for v in ("a", "c"):
            i = IDX[f"{v}_{s}"]
            t[i] = max(t[i], 0.0)
        i = IDX[f"H_{s}"]
        t[i] = min(max(t[i], H_LO), H_HI)
        if s != "r":
            ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
            v = t[ia] + t[ic]
            if v > ANGLE_MAX**2:
                t[ia] *= ANGLE_MAX**2 / v
                t[ic] *= ANGLE_MAX**2 / v
    lim = rho_bound(t)
    t[IDX["c_x"]] = min(max(t[IDX["c_x"]], -lim), lim)
    t[IDX["kappa"]] = min(max(t[IDX["kappa"]], KAPPA_RANGE[0]), KAPPA_RANGE[1])
    t[IDX["b"]] = min(max(t[IDX["b"]], B_RANGE[0]), B_RANGE[1])
    return t


def plausible_widths(data: SourceData, range_variance: float | None = None) -> NDArray[np.float64]:
    """Width of each parameter's plausible range: an angle's variances ``[0, ANGLE_MAX^2]``; the
    range's ``[0, 10 v]`` with ``v`` its variance from the misclosures' second moments (no prior;
    ``range_variance`` where there are no misclosures, as in a plan);
    H over its box; ``c_x`` over the coherence limit of those variances; ``kappa``, ``b`` their ranges.
    The covariance of an estimate adds the precision of a uniform distribution over these
    (``12 / width^2``) to the information: a parameter the data do not identify is a nuisance
    integrated over its plausible range (the Laplace approximation), so that the identified
    parameters' standard errors carry it; where the data identify a parameter it changes nothing."""
    from .fit import moment_variances

    v = float(moment_variances(data)[0]) if range_variance is None else float(range_variance)
    v_r = 10.0 * max(v, 1e-30)
    out = np.empty(P)
    out[[IDX["a_r"], IDX["c_r"]]] = v_r
    for s in ("phi", "lam"):
        out[[IDX[f"a_{s}"], IDX[f"c_{s}"]]] = ANGLE_MAX**2
    for s in ("r", "phi", "lam"):
        out[IDX[f"H_{s}"]] = H_HI - H_LO
    out[IDX["c_x"]] = 2.0 * ANGLE_MAX**2
    out[IDX["kappa"]] = KAPPA_RANGE[1] - KAPPA_RANGE[0]
    out[IDX["b"]] = B_RANGE[1] - B_RANGE[0]
    return out


@dataclass
class SpectralModel:
    """The likelihood of one data set (see the module docstring).

    Attributes
    ----------
    design
        The segments' modulation and frequency rows.
    I
        Periodogram of every row.
    u
        Weight of every row in ``log L`` (1, 1/2 at ``k = 0`` with the means, 0 without).
    lever
        ``1 - h`` at the ``k = 0`` rows, 1 elsewhere.
    cluster
        Line of every row (the independent units of the per-line scores).
    """

    design: Design
    I: NDArray[np.float64]
    u: NDArray[np.float64]
    lever: NDArray[np.float64]
    cluster: NDArray[np.int64]
    n_clusters: int
    with_means: bool
    W: dict[str, NDArray[np.float64]]
    coef: dict[str, NDArray[np.float64]]
    delta: dict[str, NDArray[np.float64]]
    n_max: int
    plausible: NDArray[np.float64]  # (12,) width of each parameter's plausible range
    across_term: Any = None  # the line sums' likelihood of a time model (continuous.MeansTerm)

    @property
    def data(self) -> SourceData:
        return self.design.data

    @property
    def n_frequencies(self) -> int:
        """Rows that enter the likelihood."""
        return int(np.count_nonzero(self.u))

    @classmethod
    def build(
        cls, data: SourceData, with_means: bool = True, design: Design | None = None, periodogram: bool = True
    ) -> SpectralModel:
        """The likelihood of ``data``; ``with_means``: the segments' means enter it (lines
        independent); ``periodogram`` false: the Jacobians only (the Cramer-Rao bound of a plan)."""
        des = design if design is not None else Design.build(data)
        if des.n_rows == 0:
            raise TlsnoiseError("no segment for the source fit", field="region")
        k0 = des.k0
        I = des.periodogram() if periodogram else np.zeros(des.n_rows)
        u = np.where(k0, 0.5 if with_means else 0.0, 1.0)
        h = mean_leverage(data) if data.projected else np.zeros(data.lengths.size)
        lever = np.where(k0, 1.0 - h[des.row_seg], 1.0)
        line_ids = data.line_id
        cluster = line_ids[des.row_seg]
        _, cluster = np.unique(cluster, return_inverse=True)
        nrm = TWO_PI * des.n_obs
        W = {s: (des.A0[s] / nrm)[des.row_seg] for s in ("r", "phi", "lam")}
        coef = {
            "r": pair_coefficients(des.beta["r"]),
            "phi": pair_coefficients(des.beta["phi"]),
            "lam": pair_coefficients(des.beta["lam"]),
            "x": pair_coefficients(des.beta["phi"], des.beta["lam"]),
        }
        delta = {}
        for s in ("r", "phi", "lam", "x"):
            delta[s] = _poly_delta(des, coef[s], des.A0[s])
        return cls(
            des,
            I,
            u,
            lever,
            cluster.astype(np.int64),
            int(cluster.max()) + 1 if cluster.size else 0,
            with_means,
            W,
            coef,
            delta,
            int(max(data.span.max(), 2)),
            plausible_widths(data),
        )

    def with_time_term(self, term: Any) -> SpectralModel:
        """The within-line likelihood plus the exact likelihood of the line sums ``term``
        (:class:`~tlsnoise.noise.sources.continuous.MeansTerm`) in place of the means' rows."""
        from dataclasses import replace

        return replace(self, u=np.where(self.design.k0, 0.0, 1.0), with_means=False, across_term=term)

    def extra(self, theta: NDArray[np.float64], E: NDArray[np.float64], D: NDArray[np.float64] | None = None):
        """``(-2 log L, score, information)`` of the line sums' term (0, ``None``, ``None`` without one)."""
        if self.across_term is None:
            return 0.0, None, None
        return self.across_term.evaluate(theta, E, D)

    def with_means_weight(self, with_means: bool) -> SpectralModel:
        """The same model with the means in or out of the likelihood."""
        from dataclasses import replace

        return replace(
            self, u=np.where(self.design.k0, 0.5 if with_means else 0.0, 1.0), with_means=with_means
        )

    # ------------------------------------------------------------------ evaluation

    def evaluate(self, theta: NDArray[np.float64], deriv: bool = True):
        """Expected periodogram ``E`` of every row at ``theta`` and, ``deriv``, ``dE/dtheta``
        ``(rows, 12)``."""
        des = self.design
        th = theta
        H = {"r": th[IDX["H_r"]], "phi": th[IDX["H_phi"]], "lam": th[IDX["H_lam"]]}
        H["x"] = 0.5 * (H["phi"] + H["lam"])
        kappa, b = th[IDX["kappa"]], th[IDX["b"]]
        cx = th[IDX["c_x"]]
        need_x = deriv or cx != 0.0
        varying_r = bool(kappa or b) or (deriv and bool(self._range_free))
        srcs = ("r", "phi", "lam", "x")
        lags = np.arange(self.n_max)
        acv = np.stack([fgn_acvf(H[s], lags) for s in srcs])
        dacv = np.stack([fgn_acvf_dH(H[s], lags) for s in srcs]) if deriv else None

        # range modulation (depends on kappa, b)
        if varying_r:
            beta_r, A0_r, dr = des.range_modulation(kappa, b, deriv)
            coef_r = pair_coefficients(beta_r)
            W_r = (A0_r / (TWO_PI * des.n_obs))[des.row_seg]
            delta_r = _poly_delta(des, coef_r, A0_r)
        else:
            coef_r, W_r, delta_r, dr = self.coef["r"], self.W["r"], self.delta["r"], None
        coefs = {"r": coef_r, "phi": self.coef["phi"], "lam": self.coef["lam"], "x": self.coef["x"]}
        deltas = {"r": delta_r, "phi": self.delta["phi"], "lam": self.delta["lam"], "x": self.delta["x"]}
        nrow = des.n_rows
        G = {s: np.empty(nrow) for s in srcs}
        dG = {s: np.empty(nrow) for s in srcs} if deriv else None
        dGr = None
        if deriv and dr is not None and self._range_free:
            # the derivatives of the range model's free parameters only (kappa "k", b "b")
            (dbk, dbb), (dAk, dAb), _ = dr
            dbeta, dA0 = {"k": dbk, "b": dbb}, {"k": dAk, "b": dAb}
            wanted = [n[0] for n in self._range_free]
            # d(beta beta^T)/dkappa as pair weights: products of beta with its derivative
            dcoef = {n: _pair_derivative(beta_r, dbeta[n]) for n in wanted}
            ddelta = {n: _poly_delta(des, dcoef[n], dA0[n]) for n in wanted}
            dGr = {n: np.empty(nrow) for n in wanted}
        # the polynomial segments: one batched product per length of every coefficient set with its
        # table (values, H-derivatives, and the range's kappa/b derivatives)
        tab_src = [s for s in srcs if s != "x" or need_x]
        tabs = dict(zip(tab_src, des.htab.evaluate_many([float(H[s]) for s in tab_src], deriv), strict=True))
        keys = [(s, coefs[s], tabs[s][0]) for s in tabs]
        if deriv:
            keys += [("d" + s, coefs[s], tabs[s][1]) for s in tabs]
        if dGr is not None:
            keys += [("d" + n, dcoef[n], tabs["r"][0]) for n in dGr]
        Cst = np.stack([k[1] for k in keys])  # (q, segments, 6)
        Tst = np.stack([k[2] for k in keys])  # (q, 6, table columns)
        Gall = np.empty((len(keys), nrow))
        for g, off in zip(des.poly, des.htab.offsets[:-1], strict=True):
            out = np.matmul(Cst[:, g.segs, :], Tst[:, :, off : off + g.nf + 1])
            Gall[:, g.rows] = out.reshape(len(keys), -1)
        for i, (name, _, _) in enumerate(keys):
            if name in G:
                G[name] = Gall[i]
            elif name[1:] in G:
                dG[name[1:]] = Gall[i]
            else:
                dGr[name[1:]] = Gall[i]
        if des.lag:
            d = des.data
            if varying_r:
                v_all = d.B[:, 0] * _range_factor(d, kappa, b)  # once per evaluation
                li = d.log_int if d.log_int is not None else np.zeros(d.m)
            names = [s for s in srcs if s != "x" or need_x]
            if dGr is not None:  # the modulation's kappa and b derivatives, once per evaluation
                v_d = {"k": v_all * d.log_inc, "b": v_all * li}
            for g in des.lag:
                if varying_r:
                    mod = np.where(g.mask > 0, v_all[g.idx], 0.0)
                    # the auto product and the products with the modulation's derivatives: one FFT of
                    # the modulation for all of them
                    mods_d = [np.where(g.mask > 0, v_d[n][g.idx], 0.0) for n in dGr or ()]
                    A_r, *A_d = _xcorr_many(mod, mods_d)
                    A_r = A_r / 2.0
                else:
                    A_r = g.A["r"]
                prods = {"r": A_r, "phi": g.A["phi"], "lam": g.A["lam"], "x": g.A["x"]}
                # every source's value (and H-derivative) of this group in one FFT
                P_st = [prods[s] for s in names]
                C_st = [acv[srcs.index(s)] for s in names]
                if deriv:
                    P_st += [prods[s] for s in names]
                    C_st += [dacv[srcs.index(s)] for s in names]
                if dGr is not None:
                    P_st += A_d
                    C_st += [acv[0]] * len(A_d)
                out = g.expected(np.stack(P_st), np.stack(C_st))  # (q, k, nf + 1)
                q = 0
                for s in names:
                    G[s][g.rows] = out[q].ravel()
                    q += 1
                if deriv:
                    for s in names:
                        dG[s][g.rows] = out[q].ravel()
                        q += 1
                if dGr is not None:
                    for n in dGr:
                        dGr[n][g.rows] = out[q].ravel()
                        q += 1
        for s in srcs:
            if s == "x" and not need_x:
                G[s] = np.zeros(nrow)
                continue
            G[s] += deltas[s][des.row_seg]
        if dGr is not None:
            for n in dGr:
                dGr[n] += ddelta[n][des.row_seg]
        a = {s: th[IDX[f"a_{s}"]] for s in ("r", "phi", "lam")}
        c = {s: th[IDX[f"c_{s}"]] for s in ("r", "phi", "lam")}
        Wd = {"r": W_r, "phi": self.W["phi"], "lam": self.W["lam"]}
        E = sum(a[s] * Wd[s] + c[s] * G[s] for s in ("r", "phi", "lam")) + cx * G["x"]
        E = E * self.lever
        if not deriv:
            return E, None
        D = np.zeros((nrow, P))
        for s in ("r", "phi", "lam"):
            D[:, IDX[f"a_{s}"]] = Wd[s]
            D[:, IDX[f"c_{s}"]] = G[s]
            D[:, IDX[f"H_{s}"]] = c[s] * dG[s]
        D[:, IDX["H_phi"]] += 0.5 * cx * dG["x"]
        D[:, IDX["H_lam"]] += 0.5 * cx * dG["x"]
        D[:, IDX["c_x"]] = G["x"]
        if dGr is not None:
            nrm = TWO_PI * des.n_obs
            for n in dGr:
                col = IDX["kappa" if n == "k" else "b"]
                D[:, col] = a["r"] * (dA0[n] / nrm)[des.row_seg] + c["r"] * dGr[n]
        D *= self.lever[:, None]
        return E, D

    # set by the fit: the range model's parameters whose derivatives are wanted ("kappa", "b"); the
    # columns of the others stay 0
    _range_free: tuple[str, ...] = ()

    # ------------------------------------------------------------------ likelihood

    def neg2loglik(self, E: NDArray[np.float64]) -> float:
        """``-2 log L`` (Whittle form, up to a constant) at the expected periodogram ``E``."""
        return float(2.0 * np.sum(self.u * (np.log(E) + self.I / E)))

    def score(self, E: NDArray[np.float64], D: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of ``log L``."""
        return D.T @ (self.u * (self.I - E) / (E * E))

    def information(self, E: NDArray[np.float64], D: NDArray[np.float64], block: int = 1 << 16) -> NDArray:
        """Expected information of ``log L``: ``sum u dE dE^T / E^2`` (in blocks of rows)."""
        p = D.shape[1]
        F = np.zeros((p, p))
        sw = np.sqrt(self.u)
        for a in range(0, E.size, block):
            Z = D[a : a + block] * (sw[a : a + block] / E[a : a + block])[:, None]
            F += Z.T @ Z
        return F

    def cluster_scores(self, E: NDArray[np.float64], D: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(lines, p)``: each line's share of the score of ``log L`` (its rows summed)."""
        r = self.u * (self.I - E) / (E * E)
        out = np.empty((self.n_clusters, D.shape[1]))
        for i in range(D.shape[1]):
            out[:, i] = np.bincount(self.cluster, D[:, i] * r, self.n_clusters)
        return out


def _range_factor(data: SourceData, kappa: float, b: float) -> NDArray[np.float64]:
    expo = kappa * data.log_inc
    if data.log_int is not None:
        expo = expo + b * data.log_int
    return np.exp(expo)


def _pair_derivative(beta: NDArray[np.float64], dbeta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pair weights of ``d(b b)`` = ``db b + b db``: the symmetric cross product of ``beta`` and
    ``dbeta`` (:func:`pair_coefficients`)."""
    return pair_coefficients(beta, dbeta)


def _poly_delta(des: Design, coef: NDArray[np.float64], A0: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per segment: ``(A0_exact - A0_quadratic) / (2 pi n)`` for the polynomial segments, the lag-0
    share of the modulation its quadratic leaves out (flat in frequency); 0 for the others."""
    out = np.zeros(des.data.lengths.size)
    for g in des.poly:
        p0 = g.P[:, 0]  # lag 0 of the tables (lag weight 1, divided by 2 pi n)
        out[g.segs] = A0[g.segs] / (TWO_PI * g.n) - coef[g.segs] @ p0
    return out


# ---------------------------------------------------------------------- optimiser


def _binding(theta: NDArray[np.float64], act: NDArray[np.int64], score: NDArray[np.float64]):
    """Which of the parameters ``act`` sit at a bound of the box with the score of ``log L`` pointing
    out of it: variances at 0 that would decrease, an angle's variance at its plausible maximum that
    would grow, H, ``kappa``, ``b`` at an end of their range pushing beyond it."""
    out = np.zeros(act.size, bool)
    names = [NAMES[i] for i in act]
    pos = {n: k for k, n in enumerate(names)}
    eps = 1e-9
    for k, n in enumerate(names):
        v, g = theta[act[k]], score[k]
        if n.startswith(("a_", "c_")) and v <= 0.0 and g < 0:
            out[k] = True
        elif n.startswith("H_") and ((v <= H_LO + eps and g < 0) or (v >= H_HI - eps and g > 0)):
            out[k] = True
        elif n == "kappa" and (
            (v <= KAPPA_RANGE[0] + eps and g < 0) or (v >= KAPPA_RANGE[1] - eps and g > 0)
        ):
            out[k] = True
        elif n == "b" and ((v <= B_RANGE[0] + eps and g < 0) or (v >= B_RANGE[1] - eps and g > 0)):
            out[k] = True
    for s in ("phi", "lam"):
        ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
        if theta[ia] + theta[ic] >= ANGLE_MAX**2 * (1 - 1e-9):
            for n in (f"a_{s}", f"c_{s}"):
                if n in pos and score[pos[n]] > 0:
                    out[pos[n]] = True
    return out


@dataclass(frozen=True)
class Optimum:
    """Where the bounded Fisher scoring stopped."""

    theta: NDArray[np.float64]
    neg2loglik: float
    iterations: int
    converged: bool
    E: NDArray[np.float64]
    D: NDArray[np.float64]


def fisher_scoring(
    model: SpectralModel,
    theta0: NDArray[np.float64],
    free: NDArray[np.bool_],
    max_iter: int = 300,
    tol: float = 2e-3,
    stall_after: int = 30,
    stall_gain: float = 0.05,
    decided: Callable[[float, list[float], int], bool] | None = None,
) -> Optimum:
    """Maximise ``log L`` over the ``free`` parameters from ``theta0``: damped Fisher scoring
    (Levenberg-Marquardt in coordinates scaled by the information's diagonal, each step projected on
    the parameter box, :func:`project`); stops when ``-2 log L`` falls by less than ``tol`` in a step,
    when after ``stall_after`` steps the last ten together gained less than ``stall_gain`` (a crawl
    along a ridge the data hardly determine: an unidentified nuisance), or when no step descends.
    ``decided(-2 log L, gains, iteration)``, called after every step, stops it early (not converged)
    when what the caller asks of the fit is settled (a likelihood-ratio test against a threshold:
    ``-2 log L`` only falls from step to step)."""
    model._range_free = tuple(n for n in ("kappa", "b") if free[IDX[n]])
    theta = project(theta0)
    E, D = model.evaluate(theta)
    if not np.all(E > 0):
        raise TlsnoiseError("the start of the source fit gives a non-positive spectrum", field="sources")
    x_n2, x_score, x_info = model.extra(theta, E, D)
    L = model.neg2loglik(E) + x_n2
    lam = 1e-3
    act = np.flatnonzero(free)
    it = 0
    converged = act.size == 0
    gains: list[float] = []
    for it in range(1, max_iter + 1 if act.size else 1):
        Da = D[:, act]
        G_all = model.score(E, Da)
        if x_score is not None:
            G_all = G_all + x_score[act]
        # active set: a parameter at a bound whose score points out of the box is held for this
        # step (a projected step would push against the bound and move the others little)
        keep = ~_binding(theta, act, G_all)
        if not keep.any():
            converged = True
            break
        step_idx = act[keep]
        G = G_all[keep]
        F = model.information(E, Da[:, keep])
        if x_info is not None:
            F = F + x_info[np.ix_(step_idx, step_idx)]
        sc = np.sqrt(np.diag(F))
        sc[sc == 0] = 1.0
        Fs = F / np.outer(sc, sc)
        Gs = G / sc
        improved = False
        tries = 0
        while lam < 1e12:
            try:
                step = np.linalg.solve(Fs + lam * np.eye(step_idx.size), Gs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            t_new = theta.copy()
            t_new[step_idx] += step / sc
            t_new = project(t_new)
            # the first try of a step also takes the derivatives (most steps are taken at the first
            # try; the values are those of an evaluation without them, to rounding)
            E_new, D_new = model.evaluate(t_new, deriv=tries == 0)
            tries += 1
            if np.all(E_new > 0):
                L_new = model.neg2loglik(E_new) + model.extra(t_new, E_new)[0]
                if L_new <= L:
                    improved = True
                    break
            lam *= 4.0
        if not improved:
            converged = True  # no descent direction left: a (possibly bounded) minimum
            break
        dL = L - L_new
        theta = t_new
        L = L_new
        lam = max(lam / 3.0, 1e-10)
        if D_new is not None:
            E, D = E_new, D_new
        else:
            E, D = model.evaluate(theta)
        x_n2, x_score, x_info = model.extra(theta, E, D)
        gains.append(dL)
        if dL <= tol or (it >= stall_after and sum(gains[-10:]) <= stall_gain):
            # converged, or crawling along a flat ridge (a direction the data hardly determine)
            converged = True
            break
        if decided is not None and decided(L, gains, it):
            break
    return Optimum(theta, L, it, converged, E, D)
