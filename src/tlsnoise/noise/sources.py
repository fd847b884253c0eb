"""The noise of the observations themselves, estimated from the misclosures of one or several planes.

With one condition per point (the plane, Eq. 1), the residuals of a point are multiples of its
misclosure, so the residual series of section 3 describe the misclosure, not the range and angle
noise.  This module estimates the noise of each observation (range ``r``, vertical angle ``phi``,
horizontal angle ``lam``) from the misclosures ``w_i = n^T P(l_i) - d`` of the inliers of one or
several targets (docs/method.md, step 9).

Model
-----
``w_i = B_r,i e_r,i + B_phi,i e_phi,i + B_lam,i e_lam,i`` with ``B`` the condition Jacobian
(:func:`tlsnoise.geometry.ghm.condition_rows`).  Each source ``s`` is stationary in time along a
scanning line (rows are time; gaps are real gaps; lines are independent):
white noise + fractional Gaussian noise, autocovariance
``sigma_s^2 [(1 - R_s) delta(tau) + R_s gamma_H_s(tau)]`` (the corrected Eq. 7).  The flicker parts of
``phi`` and ``lam`` may be correlated with coefficient ``rho`` (cross autocovariance
``rho sigma_phi sigma_lam sqrt(R_phi R_lam) gamma_Hx(tau)``, ``Hx = (H_phi + H_lam) / 2``).  The range
noise may depend on the incidence angle ``alpha`` and the intensity ``I`` of the return::

    sigma_r,i = sigma_r (cos alpha_i)^(-kappa) (I_i / I_ref)^b

(``kappa = 1`` is the ``1 / cos alpha`` growth of Soudarissanane et al. 2011; ``b`` the exponent of
the intensity model ``sigma = a I^b`` of Wujanz et al. 2017); ``cos alpha_i = |B_r,i|`` (the normal
against the ray), ``I_ref`` the median intensity of the points used.  ``sigma_r`` is then the range noise
at normal incidence and the median intensity.

Estimator
---------
Maximum Whittle likelihood over every contiguous run (segment) of every line of every target.
``B`` varies slowly along a line, so a segment's misclosures are locally stationary with the spectral
density ``S(w) = sum_s beta_s S_s(w) + 2 beta_x S_x(w)``, ``beta_s`` the mean of ``B_s^2`` (times the
range model's factor) over the segment and ``beta_x`` the mean of ``B_phi B_lam`` (Dahlhaus 1997 for
locally stationary processes).  ``S`` is linear in the white and flicker variances, so the fit is a
damped Fisher scoring (Levenberg-Marquardt on the Whittle score and expected information) in
``(a_s, c_s, H_s, c_x, kappa, b)``, ``a = sigma^2 (1 - R)``, ``c = sigma^2 R``; standard errors from the
inverse Fisher information, by the delta method for ``sigma, R, rho``.  :func:`exact_neg2loglik`
is the exact Gaussian likelihood of the same model (dense, for small cases: the tests check that the
Whittle estimate lies within a fraction of a standard error of its maximum).

Identifiability (documented rule)
---------------------------------
``sigma_s`` is *identified* when its relative standard error is at most 0.3; ``R_s`` and ``H_s`` when
their standard error is at most 0.15 and ``sigma_s`` is identified; ``rho`` when its standard error is
at most 0.15 and both angle sources are identified.  A source whose ``sigma`` is not identified is
fixed at the prior (``sigma`` of the prior, white: ``R = 0``) and the others are refitted; the cross
term is dropped when ``rho`` is not identified.  :data:`GEOMETRY_HINT` names the geometry that
identifies each angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from .spectra import fgn_basis, fgn_sd_and_dH

__all__ = [
    "GEOMETRY_HINT",
    "RANGE_MODELS",
    "SOURCES",
    "SourceData",
    "SourceFit",
    "exact_neg2loglik",
    "fit_sources",
    "plane_source_data",
    "source_data",
    "source_information",
]

from ..observations import CHANNELS as SOURCES

UNITS = {"r": "m", "phi": "rad", "lam": "rad"}
RANGE_MODELS = ("constant", "incidence", "intensity", "incidence+intensity")
NAMES = ("a_r", "c_r", "H_r", "a_phi", "c_phi", "H_phi", "a_lam", "c_lam", "H_lam", "c_x", "kappa", "b")
IDX = {n: i for i, n in enumerate(NAMES)}
H_LO, H_HI = 0.01, 0.99
H_HOLD = 0.9  # a detected range flicker with H above this whose sigma is not identified: H held at H_HI
KAPPA_RANGE = (-2.0, 4.0)
B_RANGE = (-3.0, 3.0)
RHO_MAX = 0.999
REL_SE_SIGMA = 0.3  # identified: relative SE of sigma at most this
SE_SHAPE = 0.15  # identified: SE of R, H, rho at most this
LR_WHITE = 5.991  # chi-square(2) 95 % quantile: flicker (c, H) against white noise
DEBIAS_MAX_N = 1024  # segments up to this length get the expected periodogram (debiased Whittle)
DEBIAS_MAX_ENTRIES = 20_000_000  # at most this many weights (160 MB) for the debiasing
INCIDENCE_SPREAD_MIN = 0.02  # SD of log(1/cos incidence) below which "auto" leaves the incidence term out
MAX_POINTS = 4_000_000  # points used by the fit (whole segments, evenly spread, above this)
TWO_PI = 2.0 * math.pi
GEOMETRY_HINT = {
    "r": "more lines of a flat target (a larger region)",
    "phi": "a target pitched by 60-75 degrees (tilted about the horizontal axis) at 10-20 m",
    "lam": "a target yawed by 60-75 degrees (turned about the vertical axis) at 10-20 m",
}


@dataclass(frozen=True)
class SourceData:
    """Misclosures and condition Jacobians of the inliers, by contiguous segment of a line.

    Attributes
    ----------
    w
        ``(m,)`` misclosures ``n^T P(l_i) - d`` [m], segment after segment, in time order.
    B
        ``(m, 3)`` condition Jacobian ``(B_r, B_phi, B_lam)`` [1, m/rad, m/rad].
    starts, lengths
        ``(k,)`` first index in ``w`` and number of samples of each segment.
    target
        ``(k,)`` target index of each segment.
    log_inc
        ``(m,)`` ``log(1 / cos alpha)`` of the incidence angle.
    log_int
        ``(m,)`` ``log I`` (raw; :func:`fit_sources` centres it on the median of all targets and
        leaves it out when it does not vary) or ``None`` when some point has no positive intensity.
    names
        One name per target.
    """

    w: NDArray[np.float64]
    B: NDArray[np.float64]
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]
    target: NDArray[np.int64]
    log_inc: NDArray[np.float64]
    log_int: NDArray[np.float64] | None
    names: tuple[str, ...] = ()

    @property
    def m(self) -> int:
        return int(self.w.size)

    @cached_property
    def seg(self) -> NDArray[np.int64]:
        """Segment index of every sample (computed once: the fit's every evaluation uses it)."""
        return np.repeat(np.arange(self.lengths.size), self.lengths)

    @cached_property
    def B_r2(self) -> NDArray[np.float64]:
        """``B_r^2`` of every sample."""
        return self.B[:, 0] ** 2

    def subset(self, keep: NDArray[np.bool_]) -> SourceData:
        """The segments where ``keep`` is true."""
        idx = np.concatenate(
            [np.arange(a, a + n) for a, n in zip(self.starts[keep], self.lengths[keep], strict=True)]
        )
        lengths = self.lengths[keep]
        starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
        return SourceData(
            self.w[idx],
            self.B[idx],
            starts,
            lengths,
            self.target[keep],
            self.log_inc[idx],
            None if self.log_int is None else self.log_int[idx],
            self.names,
        )


def source_data(
    cols: ArrayLike,
    rows: ArrayLike,
    w: ArrayLike,
    B: ArrayLike,
    intensity: ArrayLike | None = None,
    min_length: int = 64,
    name: str = "",
) -> SourceData:
    """Cut the inliers of one target into contiguous segments of lines.

    Parameters
    ----------
    cols, rows
        Line (column) and row (time index) of each inlier, sorted by line, then row.
    w, B
        Misclosure and condition Jacobian of each inlier.
    intensity
        Intensity of each inlier (``None``, NaN or constant: no intensity model).
    min_length
        Shortest segment used (shorter runs carry too few frequencies).
    """
    cols = np.asarray(cols, np.int64)
    rows = np.asarray(rows, np.int64)
    w = np.asarray(w, float)
    B = np.asarray(B, float)
    if not (cols.shape == rows.shape == w.shape and B.shape == (w.size, 3)):
        raise TlsnoiseError("cols, rows, w must have one entry per point and B three", field="B")
    if min_length < 8:
        raise TlsnoiseError(f"min_length must be >= 8, got {min_length}", field="min_length")
    brk = np.flatnonzero((np.diff(cols) != 0) | (np.diff(rows) != 1)) + 1
    a = np.r_[0, brk].astype(np.int64)
    n = np.diff(np.r_[a, w.size]).astype(np.int64)
    keep = n >= min_length
    if not keep.any():
        raise TlsnoiseError(
            f"no contiguous run of at least {min_length} samples along a line: the source model needs "
            "whole lines of the target (enlarge the region)",
            field="min_length",
        )
    idx = np.concatenate([np.arange(s, s + k) for s, k in zip(a[keep], n[keep], strict=True)])
    lengths = n[keep]
    starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
    Bk = B[idx]
    cosa = np.clip(np.abs(Bk[:, 0]), 1e-6, 1.0)
    log_int = None  # raw log intensities: centred and judged over all targets (normalise_intensity)
    if intensity is not None:
        inten = np.asarray(intensity, float)[idx]
        if np.all(np.isfinite(inten)) and np.all(inten > 0):
            log_int = np.log(inten)
    return SourceData(
        w[idx],
        Bk,
        starts,
        lengths,
        np.zeros(lengths.size, np.int64),
        -np.log(cosa),
        log_int,
        (name,),
    )


def plane_source_data(plane: Any, min_length: int = 64, name: str = "") -> SourceData:
    """The misclosures of a :class:`~tlsnoise.extraction.target.PlaneAnalysis` as segments for the
    source model (:func:`source_data`)."""
    mc = plane.misclosures
    if mc is None:
        raise TlsnoiseError("this plane analysis kept no misclosures", field="sources")
    return source_data(mc.cols, mc.rows, mc.w, mc.B, mc.intensity, min_length, name)


def combine(parts: list[SourceData]) -> SourceData:
    """The segments of several targets in one data set (one instrument model for all)."""
    if not parts:
        raise TlsnoiseError("no target", field="targets")
    offs = np.cumsum([0] + [p.m for p in parts])
    has_int = all(p.log_int is not None for p in parts)
    return SourceData(
        np.concatenate([p.w for p in parts]),
        np.concatenate([p.B for p in parts]),
        np.concatenate([p.starts + o for p, o in zip(parts, offs[:-1], strict=True)]),
        np.concatenate([p.lengths for p in parts]),
        np.concatenate([p.target + sum(len(q.names) for q in parts[:i]) for i, p in enumerate(parts)]),
        np.concatenate([p.log_inc for p in parts]),
        np.concatenate([p.log_int for p in parts]) if has_int else None,
        tuple(nm for p in parts for nm in p.names),
    )


def normalise_intensity(data: SourceData, spread_min: float = 0.01) -> SourceData:
    """``log_int`` as ``log(I / I_median)`` over all targets, or ``None`` when the intensities do not
    vary (SD of ``log I`` at most ``spread_min``) or some target has none."""
    from dataclasses import replace

    if data.log_int is None:
        return data
    li = data.log_int - np.median(data.log_int)
    return replace(data, log_int=li if float(np.std(li)) > spread_min else None)


def thin(data: SourceData, max_points: int = MAX_POINTS) -> SourceData:
    """At most ``max_points`` samples: whole segments, evenly spread over the data."""
    if data.m <= max_points:
        return data
    k = data.lengths.size
    step = data.m / max_points
    keep = np.zeros(k, bool)
    keep[np.unique(np.floor(np.arange(0, k, step)).astype(int))] = True
    return data.subset(keep)


# ---------------------------------------------------------------- spectral set-up


@dataclass
class _Spectral:
    """Frequency rows: one per Fourier frequency of every segment."""

    omega: NDArray[np.float64]
    I: NDArray[np.float64]
    fseg: NDArray[np.int64]
    basis: dict[str, NDArray[np.float64]]
    beta_const: NDArray[np.float64]  # (k, 3): mean B_phi^2, B_lam^2, B_phi B_lam per segment
    data: SourceData
    groups: list[tuple[int, int, int, int]]  # (n, first row, segments, frequencies per segment)
    debiased: bool = True
    M: NDArray[np.float64] | None = None  # expected-periodogram weights, one row per (length, k)
    uidx: NDArray[np.int64] | None = None  # row of M of every debiased frequency row
    short_rows: NDArray[np.int64] | None = None  # the debiased frequency rows
    long_rows: NDArray[np.int64] | None = None  # the rows evaluated with the spectral density

    def shape(self, H: float, deriv: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Unit-variance fGn(H) at every frequency row, and its H-derivative: the expected periodogram
        of the segment's length (debiased Whittle, Sykulski et al. 2019) for the segments of at most
        :data:`DEBIAS_MAX_N` samples, the spectral density for longer ones (where the leakage the
        debiasing corrects is small) and for ``debiased=False``."""
        g = np.empty(self.omega.size)
        dg = np.empty(self.omega.size) if deriv else None
        long = self.long_rows
        if long.size:
            gl, dgl = fgn_sd_and_dH(self.omega[long], H, self.basis, deriv=deriv)
            g[long] = gl
            if deriv:
                dg[long] = dgl
        if self.M is not None:
            from .acvf import fgn_acvf, fgn_acvf_dH

            lags = np.arange(self.M.shape[1])
            u = self.M @ fgn_acvf(H, lags)
            g[self.short_rows] = u[self.uidx]
            if deriv:
                dg[self.short_rows] = (self.M @ fgn_acvf_dH(H, lags))[self.uidx]
        return g, dg

    @classmethod
    def build(cls, data: SourceData, with_periodogram: bool = True, debiased: bool = True) -> _Spectral:
        om, I, fs = [], [], []
        groups = []
        row = 0
        for n in np.unique(data.lengths):
            segs = np.flatnonzero(data.lengths == n)
            nf = (int(n) - 1) // 2
            if nf < 1:
                continue
            groups.append((int(n), row, int(segs.size), nf))
            row += int(segs.size) * nf
            w = TWO_PI * np.arange(1, nf + 1) / n
            om.append(np.tile(w, segs.size))
            fs.append(np.repeat(segs, nf))
            if with_periodogram:
                X = data.w[data.starts[segs][:, None] + np.arange(n)[None, :]]
                F = np.fft.rfft(X, axis=-1)[:, 1 : nf + 1]
                I.append(((F.real**2 + F.imag**2) / (TWO_PI * n)).ravel())
        omega = np.concatenate(om)
        fseg = np.concatenate(fs)
        Iv = np.concatenate(I) if with_periodogram else np.zeros_like(omega)
        seg = data.seg
        inv_n = 1.0 / data.lengths
        Bp, Bl = data.B[:, 1], data.B[:, 2]
        beta_c = np.stack(
            [
                np.bincount(seg, Bp * Bp, data.lengths.size) * inv_n,
                np.bincount(seg, Bl * Bl, data.lengths.size) * inv_n,
                np.bincount(seg, Bp * Bl, data.lengths.size) * inv_n,
            ],
            axis=1,
        )
        # debiased Whittle: Ibar(w_k) = (1/2pi)[c(0) + 2 sum_tau (1 - tau/n) c(tau) cos(w_k tau)] is
        # linear in the autocovariance c: one weight row per (length, k), shared by every segment
        # of that length; lengths above DEBIAS_MAX_N (or beyond the size cap) use the density
        short, uidx, blocks, n_u, entries = [], [], [], 0, 0
        nmax = 1
        if debiased:
            for n, a, k, nf in groups:
                if n > DEBIAS_MAX_N or entries + nf * n > DEBIAS_MAX_ENTRIES:
                    continue
                entries += nf * n
                nmax = max(nmax, n)
                tau = np.arange(n)
                w = TWO_PI * np.arange(1, nf + 1) / n
                blk = 2.0 * (1.0 - tau / n)[None, :] * np.cos(np.outer(w, tau))
                blk[:, 0] = 1.0
                blocks.append((n, blk / TWO_PI))
                short.append(np.arange(a, a + k * nf))
                uidx.append(np.tile(np.arange(n_u, n_u + nf), k))
                n_u += nf
        M = None
        if blocks:
            M = np.zeros((n_u, nmax))
            r0 = 0
            for n, blk in blocks:
                M[r0 : r0 + blk.shape[0], :n] = blk
                r0 += blk.shape[0]
        short_rows = np.concatenate(short) if short else np.zeros(0, np.int64)
        mask = np.ones(omega.size, bool)
        mask[short_rows] = False
        long_rows = np.flatnonzero(mask)
        basis = fgn_basis(omega[long_rows])
        return cls(
            omega,
            Iv,
            fseg,
            basis,
            beta_c,
            data,
            groups,
            debiased,
            M,
            np.concatenate(uidx) if uidx else np.zeros(0, np.int64),
            short_rows,
            long_rows,
        )

    def beta_r(self, kappa: float, b: float) -> tuple[NDArray, NDArray, NDArray]:
        """Mean of ``B_r^2 g`` per segment and its derivatives in ``kappa`` and ``b``."""
        d = self.data
        v = d.B_r2
        if kappa or b:
            expo = 2.0 * kappa * d.log_inc
            if d.log_int is not None:
                expo = expo + 2.0 * b * d.log_int
            v = v * np.exp(expo)
        seg = d.seg
        k = d.lengths.size
        inv_n = 1.0 / d.lengths
        br = np.bincount(seg, v, k) * inv_n
        dk = np.bincount(seg, 2.0 * d.log_inc * v, k) * inv_n
        db = np.bincount(seg, 2.0 * d.log_int * v, k) * inv_n if d.log_int is not None else np.zeros(k)
        return br, dk, db


def _spectrum(theta: NDArray[np.float64], sp: _Spectral, deriv: bool = True):
    """Model density ``S`` at every frequency row and ``dS/dtheta`` ``(F, 12)``."""
    a_r, c_r, H_r, a_p, c_p, H_p, a_l, c_l, H_l, c_x, kappa, b = theta
    br, dbk, dbb = sp.beta_r(kappa, b)
    f = sp.fseg
    bR = br[f]
    bP = sp.beta_const[f, 0]
    bL = sp.beta_const[f, 1]
    bX = sp.beta_const[f, 2]
    Hx = 0.5 * (H_p + H_l)
    out = {}
    for key, H in (("r", H_r), ("phi", H_p), ("lam", H_l), ("x", Hx)):
        if key == "x" and theta[9] == 0.0 and not deriv:  # not needed for S; dS/dc_x needs it
            out[key] = (np.zeros(sp.omega.size), None)
            continue
        out[key] = sp.shape(H, deriv)
    gR, dgR = out["r"]
    gP, dgP = out["phi"]
    gL, dgL = out["lam"]
    gX, dgX = out["x"]
    srcR = a_r / TWO_PI + c_r * gR
    S = bR * srcR + bP * (a_p / TWO_PI + c_p * gP) + bL * (a_l / TWO_PI + c_l * gL) + 2.0 * bX * c_x * gX
    if not deriv:
        return S, None
    D = np.empty((S.size, len(NAMES)))
    D[:, 0] = bR / TWO_PI
    D[:, 1] = bR * gR
    D[:, 2] = bR * c_r * dgR
    D[:, 3] = bP / TWO_PI
    D[:, 4] = bP * gP
    D[:, 5] = bP * c_p * dgP + bX * c_x * dgX
    D[:, 6] = bL / TWO_PI
    D[:, 7] = bL * gL
    D[:, 8] = bL * c_l * dgL + bX * c_x * dgX
    D[:, 9] = 2.0 * bX * gX
    D[:, 10] = dbk[f] * srcR
    D[:, 11] = dbb[f] * srcR
    return S, D


def _objective(S: NDArray[np.float64], I: NDArray[np.float64]) -> float:
    """Whittle ``-2 log L`` up to a constant: ``sum log S + I / S``."""
    return float(np.sum(np.log(S) + I / S))


def _project(theta: NDArray[np.float64], active: NDArray[np.bool_]) -> NDArray[np.float64]:
    t = theta.copy()
    for i in (0, 1, 3, 4, 6, 7):
        t[i] = max(t[i], 0.0)
    for i in (2, 5, 8):
        t[i] = min(max(t[i], H_LO), H_HI)
    lim = RHO_MAX * math.sqrt(t[4] * t[7])
    t[9] = min(max(t[9], -lim), lim)
    t[10] = min(max(t[10], KAPPA_RANGE[0]), KAPPA_RANGE[1])
    t[11] = min(max(t[11], B_RANGE[0]), B_RANGE[1])
    return t


def _information(D: NDArray[np.float64], S: NDArray[np.float64], block: int = 1 << 16) -> NDArray:
    """Whittle Fisher information ``sum_k dS dS^T / S^2`` (in blocks of frequencies)."""
    p = D.shape[1]
    F = np.zeros((p, p))
    for a in range(0, S.size, block):
        Z = D[a : a + block] / S[a : a + block, None]
        F += Z.T @ Z
    return F


def _lm(theta0, active, sp: _Spectral, max_iter: int = 200, tol: float = 1e-3):
    """Damped Fisher scoring on the active parameters (Levenberg-Marquardt in the coordinates scaled
    by the information's diagonal, steps projected on the bounds); stops when ``-2 log L`` falls by
    less than ``tol`` (absolute: likelihood units) in a step.  Returns ``theta, L, iterations,
    converged, S, dS``."""
    theta = _project(theta0, active)
    S, D = _spectrum(theta, sp)
    if not np.all(S > 0):
        raise TlsnoiseError("the start of the source fit gives a non-positive spectrum", field="sources")
    L = _objective(S, sp.I)
    lam = 1e-3
    act = np.flatnonzero(active)
    it = 0
    converged = act.size == 0
    for it in range(1, max_iter + 1 if act.size else 1):  # noqa: B007 (returned)
        Da = D[:, act]
        G = Da.T @ ((S - sp.I) / (S * S))
        F = _information(Da, S)
        sc = np.sqrt(np.diag(F))
        sc[sc == 0] = 1.0
        Fs = F / np.outer(sc, sc)
        Gs = G / sc
        improved = False
        while lam < 1e12:
            try:
                step = -np.linalg.solve(Fs + lam * np.eye(act.size), Gs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            t_new = theta.copy()
            t_new[act] += step / sc
            t_new = _project(t_new, active)
            S_new, _ = _spectrum(t_new, sp, deriv=False)
            if np.all(S_new > 0):
                L_new = _objective(S_new, sp.I)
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
        S, D = _spectrum(theta, sp)
        if dL <= tol:
            converged = True
            break
    return theta, L, it, converged, S, D


# ---------------------------------------------------------------- results


@dataclass(frozen=True)
class SourceFit:
    """The instrument's noise per observation, estimated from the misclosures.

    ``params[s]`` holds ``sigma`` [m or rad], ``R`` (flicker share of the model variance) and ``H``
    with ``se``, ``identified``, ``at_bound`` and ``origin`` (``"estimate"`` or ``"prior"``) per
    parameter; ``cross`` holds ``rho`` likewise (or ``None`` without the cross term);
    ``range_model`` the range noise's dependence on incidence and intensity.
    """

    params: dict[str, dict[str, Any]]
    cross: dict[str, Any] | None
    range_model: dict[str, Any]
    neg2loglik: float
    n_frequencies: int
    n_points: int
    n_segments: int
    n_targets: int
    iterations: int
    converged: bool
    comparison: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    theta: NDArray[np.float64] | None = None
    cov: NDArray[np.float64] | None = None
    estimation: dict[str, Any] | None = None

    def value(self, source: str, name: str) -> float:
        return float(self.params[source][name])

    def identified(self, source: str, name: str = "sigma") -> bool:
        return bool(self.params[source]["identified"][name])

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimator": "maximum Whittle likelihood of the misclosures, white + fGn per source "
            "(locally stationary, per-segment effective coefficients)",
            "sources": {s: _jsonable(v) for s, v in self.params.items()},
            "cross": _jsonable(self.cross) if self.cross else None,
            "range_model": _jsonable(self.range_model),
            "neg2loglik_whittle": self.neg2loglik,
            "n_frequencies": self.n_frequencies,
            "n_points": self.n_points,
            "n_segments": self.n_segments,
            "n_targets": self.n_targets,
            "iterations": self.iterations,
            "converged": self.converged,
            "comparison": _jsonable(self.comparison),
            "estimation": _jsonable(self.estimation),
            "notes": list(self.notes),
            "rule": {
                "sigma": f"identified when SE / sigma <= {REL_SE_SIGMA}",
                "R, H, rho": f"identified when SE <= {SE_SHAPE} and sigma is identified",
            },
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _covariance(F: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of the information, directions without information at infinite variance."""
    if F.size == 0:
        return F.copy()
    sc = np.sqrt(np.diag(F))
    sc[sc == 0] = 1.0
    Fs = F / np.outer(sc, sc)
    ev, V = np.linalg.eigh(Fs)
    ev = np.where(ev > 1e-12 * max(ev.max(), 1e-300), ev, 1e-300)
    return (V / ev) @ V.T / np.outer(sc, sc)


def _derived(theta, cov, active, fixed_prior: dict[str, float], fixed_cross: bool, range_kind: str):
    """``sigma, R, H`` per source and ``rho`` with delta-method SEs and the identifiability rule."""
    full = np.full((len(NAMES), len(NAMES)), 0.0)
    act = np.flatnonzero(active)
    full[np.ix_(act, act)] = cov

    def se_of(grad: NDArray[np.float64]) -> float:
        with np.errstate(over="ignore", invalid="ignore"):
            v = float(grad @ full @ grad)
        return math.sqrt(v) if v >= 0 and math.isfinite(v) else math.inf

    params: dict[str, dict[str, Any]] = {}
    for k, s in enumerate(SOURCES):
        ia, ic, ih = 3 * k, 3 * k + 1, 3 * k + 2
        a, c, H = theta[ia], theta[ic], theta[ih]
        var = a + c
        if s in fixed_prior:
            params[s] = {
                "sigma": fixed_prior[s],
                "R": 0.0,
                "H": 0.5,
                "se": {"sigma": None, "R": None, "H": None},
                "identified": {"sigma": False, "R": False, "H": False},
                "at_bound": {"sigma": False, "R": False, "H": False},
                "origin": {"sigma": "prior", "R": "prior", "H": "prior"},
                "unit": UNITS[s],
                "note": f"not identified by this geometry: {GEOMETRY_HINT[s]} would identify it",
            }
            continue
        sigma = math.sqrt(max(var, 0.0))
        g_sig = np.zeros(len(NAMES))
        g_R = np.zeros(len(NAMES))
        g_H = np.zeros(len(NAMES))
        if var > 0:
            g_sig[ia] = g_sig[ic] = 0.5 / sigma
            g_R[ia] = -c / var**2
            g_R[ic] = a / var**2
        g_H[ih] = 1.0
        se_sig, se_R = se_of(g_sig), se_of(g_R)
        se_H = se_of(g_H) if active[ih] else math.inf
        R = c / var if var > 0 else 0.0
        sig_id = bool(sigma > 0 and se_sig <= REL_SE_SIGMA * sigma)
        R_id = bool(sig_id and se_R <= SE_SHAPE)
        H_id = bool(sig_id and R_id and R > 0.02 and se_H <= SE_SHAPE)
        params[s] = {
            "sigma": sigma,
            "R": R,
            "H": float(H),
            "se": {"sigma": se_sig, "R": se_R, "H": se_H},
            "identified": {"sigma": sig_id, "R": R_id, "H": H_id},
            "at_bound": {
                "sigma": bool(var <= 0),
                "R": bool(a <= 0 or c <= 0),
                "H": bool(H <= H_LO + 1e-9 or H >= H_HI - 1e-9),
            },
            "origin": {"sigma": "estimate", "R": "estimate", "H": "estimate" if H_id else "prior"},
            "unit": UNITS[s],
        }
        if sig_id:
            lo, hi = _log_interval(sigma, se_sig)
            params[s]["ci95"] = {"sigma": [lo, hi]}
            if R_id:
                params[s]["ci95"]["R"] = [max(0.0, R - 1.96 * se_R), min(1.0, R + 1.96 * se_R)]
            if H_id:
                params[s]["ci95"]["H"] = [max(0.0, H - 1.96 * se_H), min(1.0, H + 1.96 * se_H)]
        else:
            params[s]["note"] = f"not identified by this geometry: {GEOMETRY_HINT[s]} would identify it"
        if not H_id:
            params[s]["H_estimate"] = float(H)
    cross = None
    if not fixed_cross:
        cp, cl, cx = theta[4], theta[7], theta[9]
        den = math.sqrt(cp * cl) if cp > 0 and cl > 0 else 0.0
        rho = cx / den if den > 0 else 0.0
        g = np.zeros(len(NAMES))
        if den > 0:
            g[9] = 1.0 / den
            g[4] = -0.5 * rho / cp
            g[7] = -0.5 * rho / cl
        se_rho = se_of(g)
        ident = bool(
            params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"] and se_rho <= SE_SHAPE
        )
        cross = {
            "rho": rho,
            "se": {"rho": se_rho},
            "identified": {"rho": ident},
            "at_bound": {"rho": bool(abs(rho) >= RHO_MAX - 1e-9)},
            "H": 0.5 * (theta[5] + theta[8]),
            "r_c": None,
            "note_r_c": "Eq. 5's r_c describes the residual series (result.json summary.r_c); the "
            "source model correlates the phi and lam flicker parts by rho",
        }
    rm = {"kind": range_kind, "kappa": float(theta[10]), "b": float(theta[11])}
    rm["se"] = {
        "kappa": se_of(np.eye(len(NAMES))[10]) if active[10] else None,
        "b": se_of(np.eye(len(NAMES))[11]) if active[11] else None,
    }
    return params, cross, rm


def _log_interval(x: float, se: float) -> tuple[float, float]:
    """95 % interval of a positive quantity, symmetric on the log scale."""
    if not (x > 0 and math.isfinite(se)):
        return (0.0, math.inf)
    f = math.exp(1.96 * se / x)
    return (x / f, x * f)


def _start(sp: _Spectral, prior: dict[str, float]) -> NDArray[np.float64]:
    """Start values: the angles at the prior (half white, half flicker, H = 0.75), the range variance
    from the misclosures' variance left over by them."""
    d = sp.data
    X = d.B**2
    y = float(np.mean(d.w**2))
    ang = float(np.mean(X[:, 1]) * prior["phi"] ** 2 + np.mean(X[:, 2]) * prior["lam"] ** 2)
    var_r = max(y - ang, 0.1 * y) / max(float(np.mean(X[:, 0])), 1e-300)
    th = np.zeros(len(NAMES))
    for k, v in enumerate((var_r, prior["phi"] ** 2, prior["lam"] ** 2)):
        th[3 * k] = 0.5 * v
        th[3 * k + 1] = 0.5 * v
        th[3 * k + 2] = 0.75
    return th


def fit_sources(
    data: SourceData,
    prior: dict[str, float] | None = None,
    range_models: tuple[str, ...] | str = "auto",
    cross: bool = True,
    criterion: str = "bic",
    max_points: int = MAX_POINTS,
    debiased: bool = True,
) -> SourceFit:
    """Maximum-likelihood estimate of the range, phi and lam noise (see the module docstring).

    Parameters
    ----------
    data
        Segments of one or several targets (:func:`source_data`, :func:`combine`).
    prior
        Prior standard deviations ``{"r": m, "phi": rad, "lam": rad}``: the values used for a source
        that the geometry does not identify (default 0.3 mm and 2 arcseconds).
    range_models
        Candidates for the range noise's dependence (:data:`RANGE_MODELS`); ``"auto"``: constant,
        incidence where the incidence angle varies (SD of ``log(1/cos alpha)`` above
        :data:`INCIDENCE_SPREAD_MIN`), the intensity models where intensities vary.  The one with the smallest
        ``criterion`` (``"bic"`` or ``"aic"`` of the Whittle likelihood) is kept.
    cross
        Estimate the correlation ``rho`` of the phi and lam flicker parts.
    max_points
        Samples used at most (whole segments, evenly spread; :func:`thin`).
    debiased
        Refine the chosen model with the debiased Whittle likelihood (the expected periodogram of
        each segment's length instead of the spectral density; Sykulski et al. 2019): removes the
        leakage bias of H and R on segments of a few hundred samples (measured: sigma_r +2.9 %,
        R +0.015, H +0.011 with 70-78 % coverage of the 95 % intervals without it;
        ``docs/validation_sources.md``).
    """
    from threadpoolctl import threadpool_limits

    from ..units import ARCSEC

    prior = dict({"r": 0.3e-3, "phi": 2 * ARCSEC, "lam": 2 * ARCSEC}, **(prior or {}))
    if criterion not in ("bic", "aic"):
        raise TlsnoiseError(f"criterion must be 'bic' or 'aic', got {criterion!r}", field="criterion")
    data = normalise_intensity(thin(data, max_points))
    if isinstance(range_models, str):
        if range_models == "auto":
            # the incidence term only where incidence varies (else it is sigma_r itself), the
            # intensity terms only where intensities vary
            inc = float(np.std(data.log_inc)) > INCIDENCE_SPREAD_MIN
            ints = data.log_int is not None
            range_models = ("constant",) + (("incidence",) if inc else ()) + (("intensity",) if ints else ())
            range_models += ("incidence+intensity",) if inc and ints else ()
        else:
            range_models = (range_models,)
    for rmk in range_models:
        if rmk not in RANGE_MODELS:
            raise TlsnoiseError(
                f"range model must be one of {RANGE_MODELS}, got {rmk!r}", field="range_model"
            )
        if "intensity" in rmk and data.log_int is None:
            raise TlsnoiseError(
                "the intensity range model needs intensities that vary over the points", field="range_model"
            )
    with threadpool_limits(1):
        # the model search (range models, which sources are identified) on the spectral density;
        # the chosen model is then refined with the debiased Whittle likelihood (below)
        sp = _Spectral.build(data, debiased=False)
        if sp.omega.size < 20:
            raise TlsnoiseError("too few frequencies for the source fit (enlarge the region)", field="region")
        start = _start(sp, prior)
        fits = []
        # the constant range model first: the others start from its estimate
        order = sorted(range_models, key=lambda k: k != "constant")
        base = None
        for rmk in order:
            if base is not None and "r" in base["fixed"]:
                break  # the range is not identified: a range model has nothing to describe
            fits.append(_fit_one(sp, start, prior, rmk, cross, warm=base))
            if rmk == "constant":
                base = fits[-1]
    n_f = sp.omega.size
    for f in fits:
        k = int(f["active"].sum())
        f["aic"] = f["L"] + 2 * k
        f["bic"] = f["L"] + k * math.log(n_f)
    # a range model is only a candidate when the range noise itself is identified
    usable = [f for f in fits if f["kind"] == "constant" or "r" not in f["fixed"]] or fits[:1]
    best = min(usable, key=lambda f: f[criterion])
    if debiased:
        with threadpool_limits(1):
            _refine(_Spectral.build(data, debiased=True), best)
    comparison = [
        {
            "range_model": f["kind"],
            "neg2loglik": f["L"],
            "k": int(f["active"].sum()),
            "aic": f["aic"],
            "bic": f["bic"],
            "chosen": f is best,
            "candidate": f in usable,
        }
        for f in fits
    ]
    params, crs, rm = _derived(
        best["theta"], best["cov"], best["active"], best["fixed"], best["no_cross"], best["kind"]
    )
    for s in best["white"] - set(best["fixed"]):
        # the likelihood-ratio test kept white noise: R = 0 by that test, not an estimate with an SE
        params[s]["flicker"] = "not detected (likelihood-ratio test against white noise, 95 %)"
        params[s]["se"]["R"] = None
        params[s].get("ci95", {}).pop("R", None)
    for s in best.get("h_bound", set()) - set(best["fixed"]):
        # H held at its upper bound: a value of the box, not an estimate (the model uses it)
        params[s]["origin"]["H"] = "bound"
        params[s]["H"] = H_HI
        params[s]["H_note"] = f"held at the upper bound {H_HI}: the data put H there (conservative)"
    notes = list(best["notes"])
    estimation = estimation_covariance(best["theta"], best["cov"], best["active"], params)
    return SourceFit(
        params,
        crs,
        rm,
        best["L"],
        int(n_f),
        data.m,
        int(data.lengths.size),
        len(set(data.target.tolist())),
        best["iterations"],
        best["converged"],
        comparison,
        notes,
        best["theta"],
        best["cov"],
        estimation,
    )


def estimation_covariance(
    theta: NDArray[np.float64], cov: NDArray[np.float64], active: NDArray[np.bool_], params: dict
) -> dict[str, Any]:
    """The joint covariance of the estimated ``sigma, R, H`` of every source (delta method).

    Only the parameters the model file takes from the estimate are listed (``origin`` "estimate",
    with a standard error): ``names`` like ``"r.sigma"``, ``"r.R"``, ``"r.H"``, and ``cov`` their
    covariance (from the inverse Fisher information, as the standard errors).  The deformation test
    draws models from it to carry the model's uncertainty into its critical value
    (:mod:`tlsnoise.adjustment.deformation`).
    """
    full = np.zeros((len(NAMES), len(NAMES)))
    act = np.flatnonzero(active)
    full[np.ix_(act, act)] = cov
    names: list[str] = []
    grads: list[NDArray[np.float64]] = []
    for k, s in enumerate(SOURCES):
        p = params[s]
        idf, se = p["identified"], p["se"]
        ia, ic, ih = 3 * k, 3 * k + 1, 3 * k + 2
        a, c = theta[ia], theta[ic]
        var = a + c
        if not idf["sigma"] or var <= 0:
            continue
        sigma = math.sqrt(var)
        g = np.zeros(len(NAMES))
        g[ia] = g[ic] = 0.5 / sigma
        names.append(f"{s}.sigma")
        grads.append(g)
        if idf["R"] and se["R"] is not None:
            g = np.zeros(len(NAMES))
            g[ia], g[ic] = -c / var**2, a / var**2
            names.append(f"{s}.R")
            grads.append(g)
            if idf["H"] and active[ih]:
                g = np.zeros(len(NAMES))
                g[ih] = 1.0
                names.append(f"{s}.H")
                grads.append(g)
    J = np.array(grads).reshape(len(grads), len(NAMES))
    C = J @ full @ J.T
    return {"names": names, "cov": C.tolist()}


def _interior(theta: NDArray[np.float64], active: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``active`` without the H of a source whose flicker variance sits at 0 (white noise: its H
    carries no information, and left in it would make the information singular along the flicker
    variance too)."""
    act = active.copy()
    for k in range(3):
        a, c = theta[3 * k], theta[3 * k + 1]
        if act[3 * k + 2] and c <= 1e-6 * (a + c):
            act[3 * k + 2] = False
    return act


def _active(kind: str, fixed: dict[str, float], no_cross: bool) -> NDArray[np.bool_]:
    act = np.ones(len(NAMES), bool)
    for k, s in enumerate(SOURCES):
        if s in fixed:
            act[3 * k : 3 * k + 3] = False
    if no_cross:
        act[9] = False
    act[10] = "incidence" in kind
    act[11] = "intensity" in kind
    return act


def _fit_one(sp: _Spectral, start, prior, kind: str, cross: bool, warm: dict | None = None) -> dict[str, Any]:
    """One range model: fit without the cross term, fix the sources that are not identified at the
    prior and refit; then, when both angle sources are identified, test whether ``rho`` would be
    (its standard error at ``rho = 0``) and fit it only then.  ``warm``: the constant range model's
    fit, the start of the others (its identified sources free, the new range terms at 0)."""
    fixed: dict[str, float] = {}
    theta = start.copy()
    theta[9] = 0.0
    notes: list[str] = []
    total_it = 0

    white: set[str] = set()  # sources whose flicker the likelihood-ratio test does not detect
    h_bound: set[str] = set()  # sources whose flicker runs to the upper bound of H: H held there

    def run(th, fixed, no_cross):
        th = th.copy()
        for k, s in enumerate(SOURCES):
            if s in fixed:
                th[3 * k], th[3 * k + 1], th[3 * k + 2] = fixed[s] ** 2, 0.0, 0.5
        if no_cross:
            th[9] = 0.0
        th[10] = th[10] if "incidence" in kind else 0.0
        th[11] = th[11] if "intensity" in kind else 0.0
        active = _active(kind, fixed, no_cross)
        for k, s in enumerate(SOURCES):
            if s in white and s not in fixed:
                th[3 * k] += th[3 * k + 1]
                th[3 * k + 1], th[3 * k + 2] = 0.0, 0.5
                active[3 * k + 1] = active[3 * k + 2] = False
            if s in h_bound and s not in fixed:
                th[3 * k + 2] = H_HI
                active[3 * k + 2] = False
        th, L, it, conv, S, D = _lm(th, active, sp)
        active = _interior(th, active)
        cov = _covariance(_information(D[:, active], S))
        return th, L, it, conv, S, D, active, cov

    # 1. the range alone, the angles white at the prior; 2. which angle sources the geometry
    # identifies, judged by the information at that fit with the angles at their start (not at a
    # free fit, where an unidentified angle flicker can run off and mimic the range flicker);
    # 3. the free fit of the identified sources, refitted while any turns out unidentified
    if warm is not None:
        # from the constant model's estimate: the new range terms start at 0, every source free,
        # judged at the free fit (the staged start below would judge the angles where the range
        # terms have absorbed them)
        fixed = {s: v for s, v in warm["fixed"].items() if s == "r"}
        best = None
        # two starts: the constant model's estimate with the new terms at 0, and the angles back at
        # their start with kappa = 1 (Soudarissanane's 1 / cos); the better likelihood is kept
        th2 = warm["theta"].copy()
        th2[3:9] = start[3:9]
        th2[10] = 1.0 if "incidence" in kind else 0.0
        for th0 in (warm["theta"].copy(), th2):
            out = run(th0, fixed, True)
            total_it += out[2]
            if best is None or out[1] < best[1]:
                best = out
        theta, L, it, conv, S, D, active, cov = best
        params, _, _ = _derived(theta, cov, active, fixed, True, kind)
    else:
        ang_prior = {s: prior[s] for s in ("phi", "lam")}
        theta, L, it, conv, S, D, active, cov = run(theta, ang_prior, True)
        total_it += it
        probe = theta.copy()
        for k in (1, 2):
            probe[3 * k : 3 * k + 3] = start[3 * k : 3 * k + 3]
        act_p = _active(kind, {}, True)
        S_p, D_p = _spectrum(probe, sp)
        params, _, _ = _derived(probe, _covariance(_information(D_p[:, act_p], S_p)), act_p, {}, True, kind)
        theta = probe

    def rel(src: str) -> float:
        return params[src]["se"]["sigma"] / max(params[src]["sigma"], 1e-300)

    for _stage in range(6):
        # one source at a time, the worst determined first: an angle the geometry does not see
        # inflates the others' standard errors until it is held
        unid = [s for s in SOURCES if s not in fixed and not params[s]["identified"]["sigma"]]
        ang = [s for s in unid if s != "r"]
        free = [a for a in ("phi", "lam") if a not in fixed]
        if ang:
            pick = max(ang, key=rel)
        elif "r" in unid and not (_stage == 0 and warm is None):
            # the range is confounded with a free angle: hold the angle, not the range (held only
            # when it fails alone)
            pick = max(free, key=rel) if free else "r"
        else:
            pick = None
        fitted = not (_stage == 0 and warm is None)  # the probe is not a fit
        if pick == "r" and fitted and "r" not in white and not params["r"]["identified"]["H"]:
            # first: is it white noise?  (an undetected flicker at H near 1 leaves its variance
            # undetermined; the white model then identifies sigma)
            white.add(pick)
            out = run(theta, fixed, True)
            lr = 2.0 * (out[1] - L)
            if lr <= LR_WHITE:
                theta, L, it, conv, S, D, active, cov = out
                total_it += it
                params, _, _ = _derived(theta, cov, active, fixed, True, kind)
                notes.append(
                    f"no flicker detected in the {pick} noise (likelihood ratio {lr:.2f} against white "
                    f"noise, below the 95 % quantile {LR_WHITE:.2f} of chi-square(2)): fitted as white noise"
                )
                if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
                    break
                continue
            white.discard(pick)
            if params["r"]["H"] >= H_HOLD:
                # flicker detected with H near 1, where its variance is hardly separable from a
                # level on lines this short: hold H at the upper bound (the most correlated model
                # the box allows, a conservative covariance) and fit sigma and R with it
                h_bound.add("r")
                h_free = float(params["r"]["H"])
                out = run(theta, fixed, True)
                p_h, _, _ = _derived(out[0], out[7], out[6], fixed, True, kind)
                if p_h["r"]["identified"]["sigma"] and p_h["r"]["identified"]["R"]:
                    theta, L, it, conv, S, D, active, cov = out
                    total_it += it
                    params = p_h
                    notes.append(
                        f"the range noise is flicker with H near 1 (estimate {h_free:.3f}), where on lines "
                        "this short the flicker variance is hardly separable from a level and sigma is "
                        f"not identified with H free: H is held at the upper bound {H_HI}, the most "
                        "correlated model the box allows (conservative for a deformation test), and "
                        "sigma and R are fitted with it"
                    )
                    if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
                        break
                    continue
                h_bound.discard("r")
        new = {pick: prior[pick]} if pick else {}
        if pick and pick != "r":  # angles far from identified (relative SE above 10) go together
            new.update({a: prior[a] for a in ang if rel(a) > 10.0})
        for s in new:
            notes.append(
                f"the {s} noise is not identified by this geometry (relative SE "
                f"{rel(s):.2g}); it is fixed at the "
                "prior "
                f"({prior[s]:.3g} {UNITS[s]}, white) and the other sources refitted (they carry what of its "
                f"noise this geometry lets into the misclosure); {GEOMETRY_HINT[s]} would identify it"
            )
        fixed = {**fixed, **new}
        theta, L, it, conv, S, D, active, cov = run(theta, fixed, True)
        total_it += it
        params, _, _ = _derived(theta, cov, active, fixed, True, kind)
        if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
            break
        if "r" not in fixed and not params["r"]["identified"]["sigma"] and params["r"]["at_bound"]["H"]:
            notes.append(
                f"the range flicker runs to H = {params['r']['H']:.3f} (a bound) and its sigma is not "
                "identified: with H near 1 on lines this short the flicker variance is hardly separable "
                "from a level; if the residual model is also not adequate (the verdict of the residual "
                "series), a trend or a curved target along the lines is the likelier cause: try a "
                "tighter or flatter region"
            )
    no_cross = True
    if cross and not fixed and params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"]:
        act_x = _active(kind, fixed, False)
        cov_x = _covariance(_information(D[:, act_x], S))
        _, crs0, _ = _derived(theta, cov_x, act_x, fixed, False, kind)
        if crs0["se"]["rho"] <= SE_SHAPE:
            th_x, L_x, it, conv_x, _, _, act_x, cov_x = run(theta, fixed, False)
            total_it += it
            _, crs, _ = _derived(th_x, cov_x, act_x, fixed, False, kind)
            if crs["identified"]["rho"]:
                theta, L, conv, active, cov, no_cross = th_x, L_x, conv_x, act_x, cov_x, False
        if no_cross:
            notes.append(
                "the phi/lam flicker correlation rho is not identified by this geometry "
                f"(SE {crs0['se']['rho']:.2g} at rho = 0): left out (rho = 0)"
            )
    elif cross:
        notes.append("the phi/lam flicker correlation rho needs both angle sources identified: left out")
    return {
        "kind": kind,
        "theta": theta,
        "L": L,
        "cov": cov,
        "active": active,
        "fixed": fixed,
        "no_cross": no_cross,
        "iterations": total_it,
        "converged": conv,
        "notes": notes,
        "white": set(white),
        "h_bound": set(h_bound),
    }


def _refine(sp: _Spectral, fit: dict[str, Any]) -> None:
    """Refit ``fit`` (a :func:`_fit_one` result) on ``sp`` from its estimate, same free parameters."""
    act = _active(fit["kind"], fit["fixed"], fit["no_cross"])
    for k, s in enumerate(SOURCES):
        if s in fit["white"] and s not in fit["fixed"]:
            act[3 * k + 1] = act[3 * k + 2] = False
        if s in fit.get("h_bound", ()) and s not in fit["fixed"]:
            act[3 * k + 2] = False
    th, L, it, conv, S, D = _lm(fit["theta"], act, sp)
    active = _interior(th, act)
    fit.update(
        theta=th,
        L=L,
        active=active,
        cov=_covariance(_information(D[:, active], S)),
        iterations=fit["iterations"] + it,
        converged=conv,
    )


def source_information(
    data: SourceData, values: dict[str, dict[str, float]], rho: float = 0.0, kappa: float = 0.0
) -> dict[str, Any]:
    """Expected standard errors (Cramer-Rao bound of the Whittle likelihood) of the source parameters
    for a planned geometry: ``data`` holds the Jacobians (its misclosures are not used), ``values``
    the assumed ``{"r"|"phi"|"lam": {"sigma", "R", "H"}}``.  Returns :meth:`SourceFit.to_dict`-like
    ``sources`` entries with ``se`` and ``identified`` (by the rule of the module docstring)."""
    sp = _Spectral.build(data, with_periodogram=False)
    th = np.zeros(len(NAMES))
    for k, s in enumerate(SOURCES):
        v = values[s]
        th[3 * k] = v["sigma"] ** 2 * (1 - v["R"])
        th[3 * k + 1] = v["sigma"] ** 2 * v["R"]
        th[3 * k + 2] = v["H"]
    th[9] = rho * math.sqrt(th[4] * th[7])
    th[10] = kappa
    no_cross = rho == 0.0
    active = _active("incidence" if kappa else "constant", {}, no_cross)
    for k in range(3):  # no flicker: H carries no information
        if th[3 * k + 1] == 0:
            active[3 * k + 2] = False
    S, D = _spectrum(th, sp)
    cov = _covariance(_information(D[:, active], S))
    params, crs, _ = _derived(th, cov, active, {}, no_cross, "constant")
    # as the fit does: the worst-determined unidentified angle is held at the prior, the rest judged
    # again, until every free source is identified or held
    held: list[int] = []
    act2 = active.copy()
    for _ in range(2):
        unid = [
            s for s in ("phi", "lam") if SOURCES.index(s) not in held and not params[s]["identified"]["sigma"]
        ]
        if not unid:
            break
        worst = max(unid, key=lambda s: params[s]["se"]["sigma"] / params[s]["sigma"])
        k = SOURCES.index(worst)
        held.append(k)
        act2[3 * k : 3 * k + 3] = False
        act2[9] = False
        p2, _, _ = _derived(th, _covariance(_information(D[:, act2], S)), act2, {}, True, "constant")
        for s in SOURCES:
            if SOURCES.index(s) not in held:
                params[s] = p2[s]
        crs = None
    return {
        "sources": _jsonable(params),
        "cross": _jsonable(crs),
        "n_points": data.m,
        "n_segments": int(data.lengths.size),
    }


def exact_neg2loglik(
    values: dict[str, dict[str, float]],
    data: SourceData,
    rho: float = 0.0,
    kappa: float = 0.0,
    b: float = 0.0,
) -> float:
    """Exact Gaussian ``-2 log L`` of the misclosures under the source model (dense per segment).

    The reference for the Whittle approximation on small cases: ``Cov(w)`` of a segment is
    ``sum_(s,s') diag(B_s g_s) T_ss' diag(B_s' g_s')`` with ``T`` the white + fGn blocks of the
    sources (and the flicker cross block), ``g_r`` the range model's factor, ``g_phi = g_lam = 1``.
    """
    from scipy.linalg import cho_factor, cho_solve

    from .acvf import fgn_acvf

    out = 0.0
    for a, n in zip(data.starts, data.lengths, strict=True):
        sl = slice(a, a + n)
        B = data.B[sl]
        expo = kappa * data.log_inc[sl] + (b * data.log_int[sl] if data.log_int is not None else 0.0)
        scale = np.stack([B[:, 0] * np.exp(expo), B[:, 1], B[:, 2]], axis=1)
        lag = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
        C = np.zeros((n, n))
        T = {}
        for k, s in enumerate(SOURCES):
            v = values[s]
            col = v["sigma"] ** 2 * v["R"] * fgn_acvf(v["H"], np.arange(n))
            col[0] += v["sigma"] ** 2 * (1 - v["R"])
            T[s] = col[lag]
            C += scale[:, k, None] * T[s] * scale[None, :, k]
        if rho:
            vp, vl = values["phi"], values["lam"]
            cx = rho * vp["sigma"] * vl["sigma"] * math.sqrt(vp["R"] * vl["R"])
            Tx = cx * fgn_acvf(0.5 * (vp["H"] + vl["H"]), np.arange(n))[lag]
            C += scale[:, 1, None] * Tx * scale[None, :, 2] + scale[:, 2, None] * Tx * scale[None, :, 1]
        cf = cho_factor(C, lower=True)
        x = data.w[sl]
        out += 2 * np.sum(np.log(np.diag(cf[0]))) + float(x @ cho_solve(cf, x)) + n * math.log(TWO_PI)
    return float(out)
