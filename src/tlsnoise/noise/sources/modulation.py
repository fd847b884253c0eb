"""How a segment's Jacobian modulates each source's noise: the expected periodogram of a modulated
stationary series, at a cost linear in the points.

A segment's misclosures are ``w_t = sum_s b_s,t e_s,t`` with ``b_s`` the condition Jacobian of source
``s`` (times the range model's factor for the range) and ``e_s`` stationary with autocovariance
``c_s``.  The expected periodogram of the (uncentred) segment is exactly (Guillaumin et al. 2017, the
modulated processes of Sykulski et al. 2019, Sec. 5)::

    E I(w) = 1 / (2 pi n_o) sum_s sum_tau c_s(tau) A_s(tau) e^{-i w tau},
    A_s(tau) = sum_u b_s,u+tau b_s,u                      (missing samples: b = 0 there)

and the phi/lam cross term likewise with ``X(tau) = sum_u (b_phi,u+tau b_lam,u + b_lam,u+tau b_phi,u)``.
``k = 0`` is the segment's mean: ``I(0) = (sum w)^2 / (2 pi n_o)``.

Two exact forms:

- **polynomial** (contiguous segments whose Jacobians a quartic describes no better than a
  quadratic, to within :data:`POLY_TOL` of ``sum b^2``: every plane seen over a few degrees):
  ``b = sum_p beta_p x^p`` on ``x`` in ``[-1, 1]`` makes ``A(tau) = sum_pq beta_p beta_q
  P_pq(n, tau)`` with lag products ``P_pq`` fixed per length, so one table per (length, H) of six
  rows serves every segment of that length; ``A(0)``
  is taken exactly (``sum b^2``), so a rough modulation (intensities that scatter from point to
  point) keeps its exact white part;
- **lag products** (segments with missing samples, or Jacobians that are not quadratic): ``A(tau)``
  of each segment by FFT, ``E I`` by one FFT of ``c A`` per segment.

Both are tested against the dense quadratic form ``a^H Cov(w) a / (2 pi n_o)``
(tests/test_sources_spectral.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import SourceData

TWO_PI = 2.0 * np.pi
POLY_TOL = 1e-4  # largest share of sum b^2 beyond a quadratic that a quartic explains (else exact)
PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # the six lag-product tables


def _lag_weights(n: int) -> NDArray[np.float64]:
    """``1`` at lag 0, ``2`` beyond: the two-sided lag sum of a symmetric product as a one-sided one."""
    w = np.full(n, 2.0)
    w[0] = 1.0
    return w


def _xcorr(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum_u a_{u+tau} b_u + b_{u+tau} a_u`` for ``tau = 0 .. n-1`` along the last axis (FFT)."""
    n = a.shape[-1]
    m = 2 * n
    fa = np.fft.rfft(a, m, axis=-1)
    fb = fa if b is a else np.fft.rfft(b, m, axis=-1)
    prod = fa * np.conj(fb)
    return np.fft.irfft(2.0 * prod.real, m, axis=-1)[..., :n]


def _xcorr_many(a: NDArray[np.float64], bs: list[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
    """``[_xcorr(a, a), _xcorr(a, b) for b in bs]`` with one FFT of ``a`` for all of them."""
    n = a.shape[-1]
    m = 2 * n
    fa = np.fft.rfft(a, m, axis=-1)
    prods = [fa * np.conj(fa)]
    if bs:
        fb = np.fft.rfft(np.stack(bs), m, axis=-1)
        prods += [fa * np.conj(f) for f in fb]
    out = np.fft.irfft(2.0 * np.stack(prods).real, m, axis=-1)[..., :n]
    return list(out)


@dataclass
class PolyLength:
    """The contiguous, quadratically modulated segments of one length ``n``."""

    n: int
    segs: NDArray[np.int64]  # their indices in the data
    rows: slice  # their frequency rows (segment after segment, k = 0 .. nf)
    P: NDArray[np.float64]  # (6, n) lag products times the lag weights, divided by 2 pi n
    nf: int

    def table(self, acvf: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(..., 6, nf + 1)``: ``1/(2 pi n) sum_tau' c(tau) P_pq(tau) cos(w_k tau)`` for each
        leading row of ``acvf`` (``(..., >= n)``)."""
        v = self.P * acvf[..., None, : self.n]
        return np.fft.rfft(v, axis=-1).real[..., : self.nf + 1]


H_EDGES = (0.01, 0.3, 0.5, 0.65, 0.8, 0.9, 0.95, 0.99)  # intervals of H for the tables' polynomials
H_DEGREE = 12  # Chebyshev degree in H per interval (measured: 4e-11 of the largest entry, 1e-8 in dH)


class HTables:
    """The quadratic tables of every length as polynomials in H: on each interval of
    :data:`H_EDGES` a Chebyshev series of degree :data:`H_DEGREE`, built on first use from the exact
    tables at the Chebyshev nodes (FFTs of every length once per interval), then evaluated, with its
    H-derivative, as one matrix product for all lengths.  Interpolation error measured for lengths
    64-4000: at most 4e-11 of the largest table entry, 1e-8 of the largest derivative
    (tests/test_sources_spectral.py checks 1e-9 and 1e-6)."""

    def __init__(self, poly: list[PolyLength]):
        self.poly = poly
        self.offsets = np.cumsum([0] + [g.nf + 1 for g in poly])
        self.coef: dict[int, NDArray[np.float64]] = {}
        x = np.cos(np.pi * (np.arange(H_DEGREE + 1) + 0.5) / (H_DEGREE + 1))
        self.nodes = x
        # the Chebyshev fit at the nodes is a fixed linear map: T_j(x_i) inverted
        V = np.polynomial.chebyshev.chebvander(x, H_DEGREE)
        self.fit = np.linalg.inv(V)

    def _build(self, i: int) -> NDArray[np.float64]:
        from ..acvf import fgn_acvf

        a, b = H_EDGES[i], H_EDGES[i + 1]
        Hn = a + (b - a) * (self.nodes + 1) / 2
        n_max = max((g.n for g in self.poly), default=2)
        acv = np.stack([fgn_acvf(h, np.arange(n_max)) for h in Hn])  # (nodes, n_max)
        out = np.empty((6, int(self.offsets[-1]), H_DEGREE + 1))
        for g, off in zip(self.poly, self.offsets[:-1], strict=True):
            vals = g.table(acv)  # (nodes, 6, nf + 1)
            out[:, off : off + g.nf + 1, :] = np.einsum("jn,nmk->mkj", self.fit, vals)
        self.coef[i] = out
        return out

    def evaluate_many(self, Hs: list[float], deriv: bool) -> list[tuple[Any, Any]]:
        """``(T, dT/dH)`` of every length at each of ``Hs``: ``(6, sum (nf + 1))`` each (``dT`` None
        unless ``deriv``); the values of one interval of H in one pass over its table (a matrix
        product with all their Chebyshev vectors)."""
        out: list[tuple[Any, Any]] = [(None, None)] * len(Hs)
        where = [int(np.clip(np.searchsorted(H_EDGES, H, side="right") - 1, 0, len(H_EDGES) - 2)) for H in Hs]
        for i in sorted(set(where)):
            c = self.coef.get(i)
            if c is None:
                c = self._build(i)
            a, b = H_EDGES[i], H_EDGES[i + 1]
            js = [j for j, w in enumerate(where) if w == i]
            vecs = []
            for j in js:
                x = 2.0 * (Hs[j] - a) / (b - a) - 1.0
                vecs.append(np.polynomial.chebyshev.chebvander(np.array([x]), H_DEGREE)[0])
                if deriv:
                    # d T_j / dx = j U_{j-1}(x)
                    u = np.zeros(H_DEGREE + 1)
                    u[1:] = np.arange(1, H_DEGREE + 1) * _chebu(x, H_DEGREE - 1)
                    vecs.append(u * (2.0 / (b - a)))
            R = c @ np.stack(vecs, axis=1)  # (6, columns, vectors)
            step = 2 if deriv else 1
            for q, j in enumerate(js):
                out[j] = (R[:, :, step * q], R[:, :, step * q + 1] if deriv else None)
        return out


def _chebu(x: float, n: int) -> NDArray[np.float64]:
    """Chebyshev polynomials of the second kind ``U_0 .. U_n`` at ``x``."""
    out = np.empty(n + 1)
    out[0] = 1.0
    if n >= 1:
        out[1] = 2.0 * x
    for k in range(2, n + 1):
        out[k] = 2.0 * x * out[k - 1] - out[k - 2]
    return out


@dataclass
class LagGroup:
    """Segments of one span ``n`` whose modulation is taken exactly (missing samples, or Jacobians
    that are not quadratic)."""

    n: int
    segs: NDArray[np.int64]
    rows: slice
    nf: int
    mask: NDArray[np.float64]  # (k, n) 1 where observed
    n_obs: NDArray[np.float64]  # (k,)
    idx: NDArray[np.int64]  # (k, n) sample index into the data (valid where mask)
    A: dict[str, NDArray[np.float64]]  # fixed lag products: "phi", "lam", "x" (and "r" when fixed)

    def expected(self, prod: NDArray[np.float64], acvf: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(..., k, nf + 1)``: ``1/(2 pi n_o) sum_tau' c(tau) A(tau) cos(w_k tau)`` for lag products
        ``prod`` ``(..., k, n)`` and autocovariances ``acvf`` ``(..., >= n)``."""
        v = prod * (acvf[..., None, : self.n] * _lag_weights(self.n))
        return np.fft.rfft(v, axis=-1).real[..., : self.nf + 1] / (TWO_PI * self.n_obs[:, None])


@dataclass
class Design:
    """The modulation of every segment of a :class:`~tlsnoise.noise.sources.data.SourceData`, and its
    frequency rows (``k = 0 .. floor((span - 1) / 2)`` of every segment)."""

    data: SourceData
    poly: list[PolyLength]
    lag: list[LagGroup]
    n_rows: int
    row_seg: NDArray[np.int64]  # segment of every row
    row_k: NDArray[np.int64]  # frequency index of every row
    x: NDArray[np.float64]  # (m,) position of every sample on [-1, 1] within its segment
    ginv: NDArray[np.float64]  # (k, 3, 3) inverse Gram matrices of the quadratic basis, per segment
    beta: dict[str, NDArray[np.float64]]  # (k, 3) quadratic coefficients of the fixed Jacobians
    A0: dict[str, NDArray[np.float64]]  # (k,) exact lag-0 products: sum b^2 (and 2 sum b_phi b_lam)
    n_obs: NDArray[np.float64]  # (k,) observed samples per segment
    htab: HTables | None = None

    @property
    def k0(self) -> NDArray[np.bool_]:
        """Rows of frequency 0 (the segments' means)."""
        return self.row_k == 0

    @classmethod
    def build(cls, data: SourceData, poly_tol: float = POLY_TOL) -> Design:
        """Sort the segments into the two exact forms (see the module docstring)."""
        k = data.lengths.size
        seg = data.seg
        span = data.span
        pos = data.pos if data.pos is not None else np.arange(data.m) - np.repeat(data.starts, data.lengths)
        half = np.maximum(span - 1, 1) / 2.0
        x = (pos - half[seg]) / half[seg]
        # Gram matrices of (1, x, x^2) and of (1, x, .., x^4) over each segment's observed samples
        pw = [np.ones(data.m), x]
        for _ in range(7):
            pw.append(pw[-1] * x)
        mom = np.stack([np.bincount(seg, p, k) for p in pw], axis=1)  # (k, 9)
        gram = mom[:, np.add.outer(np.arange(3), np.arange(3))]
        gram4 = mom[:, np.add.outer(np.arange(5), np.arange(5))]
        # a segment of fewer than five distinct positions: its quartic is not determined
        ok = data.lengths >= 5
        ginv = np.zeros((k, 3, 3))
        ginv[ok] = np.linalg.inv(gram[ok])
        g4inv = np.zeros((k, 5, 5))
        g4inv[ok] = np.linalg.pinv(gram4[ok])
        Bp, Bl = data.B[:, 1], data.B[:, 2]
        geo = {"r": data.B[:, 0], "phi": Bp, "lam": Bl}
        beta, struct = {}, np.zeros(k)
        A0 = {}
        for s, b in geo.items():
            m_ = np.stack([np.bincount(seg, b * p, k) for p in pw[:5]], axis=1)
            beta[s] = np.einsum("jpq,jq->jp", ginv, m_[:, :3])
            A0[s] = np.bincount(seg, b * b, k)
            # the share of sum b^2 a quartic explains beyond the quadratic: structure the quadratic
            # misses (point-to-point scatter of the Jacobians, evaluated at the noisy observations,
            # a quartic does not explain either)
            q2 = np.einsum("jp,jp->j", beta[s], m_[:, :3])
            q4 = np.einsum("jp,jpq,jq->j", m_, g4inv, m_)
            struct = np.maximum(struct, (q4 - q2) / np.maximum(A0[s], 1e-300))
        A0["x"] = 2.0 * np.bincount(seg, Bp * Bl, k)
        contiguous = span == data.lengths
        use_poly = contiguous & ok & (struct <= poly_tol)
        poly, lag = [], []
        row = 0
        row_seg, row_k = [], []
        for n in np.unique(data.lengths[use_poly]):
            segs = np.flatnonzero(use_poly & (data.lengths == n))
            nf = (int(n) - 1) // 2
            P = _poly_lag_products(int(n))
            poly.append(PolyLength(int(n), segs, slice(row, row + segs.size * (nf + 1)), P, nf))
            row_seg.append(np.repeat(segs, nf + 1))
            row_k.append(np.tile(np.arange(nf + 1), segs.size))
            row += segs.size * (nf + 1)
        for n in np.unique(span[~use_poly]):
            segs = np.flatnonzero(~use_poly & (span == n))
            nf = (int(n) - 1) // 2
            n = int(n)
            mask = np.zeros((segs.size, n))
            idx = np.zeros((segs.size, n), np.int64)
            for j, sg in enumerate(segs):
                sl = slice(data.starts[sg], data.starts[sg] + data.lengths[sg])
                mask[j, pos[sl]] = 1.0
                idx[j, pos[sl]] = np.arange(sl.start, sl.stop)
            grp = LagGroup(
                n, segs, slice(row, row + segs.size * (nf + 1)), nf, mask, mask.sum(axis=1), idx, {}
            )
            mods = {s: np.where(mask > 0, b[idx], 0.0) for s, b in geo.items()}
            grp.A = {
                "r": _xcorr(mods["r"], mods["r"]) / 2.0,
                "phi": _xcorr(mods["phi"], mods["phi"]) / 2.0,
                "lam": _xcorr(mods["lam"], mods["lam"]) / 2.0,
                "x": _xcorr(mods["phi"], mods["lam"]),
            }
            lag.append(grp)
            row_seg.append(np.repeat(segs, nf + 1))
            row_k.append(np.tile(np.arange(nf + 1), segs.size))
            row += segs.size * (nf + 1)
        return cls(
            data,
            poly,
            lag,
            row,
            np.concatenate(row_seg) if row_seg else np.zeros(0, np.int64),
            np.concatenate(row_k) if row_k else np.zeros(0, np.int64),
            x,
            ginv,
            beta,
            A0,
            data.lengths.astype(float),
            HTables(poly),
        )

    def periodogram(self) -> NDArray[np.float64]:
        """``I(w_k) = |sum_t w_t e^{-i w_k t}|^2 / (2 pi n_o)`` of every row (uncentred; missing
        samples are zeros on the segment's time axis)."""
        d = self.data
        out = np.empty(self.n_rows)
        for g in self.poly:
            X = d.w[d.starts[g.segs][:, None] + np.arange(g.n)[None, :]]
            F = np.fft.rfft(X, axis=-1)[:, : g.nf + 1]
            out[g.rows] = ((F.real**2 + F.imag**2) / (TWO_PI * g.n)).ravel()
        for g in self.lag:
            X = np.where(g.mask > 0, d.w[g.idx], 0.0)
            F = np.fft.rfft(X, axis=-1)[:, : g.nf + 1]
            out[g.rows] = ((F.real**2 + F.imag**2) / (TWO_PI * g.n_obs[:, None])).ravel()
        return out

    # ------------------------------------------------------------------ the range model's factor

    def range_modulation(self, kappa: float, b: float, deriv: bool):
        """The range's modulation ``B_r exp(kappa log_inc + b log_int)``: its quadratic coefficients
        ``(k, 3)``, exact ``A(0)`` ``(k,)`` and, ``deriv``, their derivatives in ``kappa`` and ``b``
        (``None`` where the factor is 1 and ``deriv`` is false)."""
        d = self.data
        if not (kappa or b) and not deriv:
            return self.beta["r"], self.A0["r"], None
        expo = kappa * d.log_inc
        if d.log_int is not None:
            expo = expo + b * d.log_int
        v = d.B[:, 0] * np.exp(expo)
        li = d.log_int if d.log_int is not None else np.zeros(d.m)
        # every per-segment sum in one pass: the columns v x^p (and v log_inc x^p, v log_int x^p), v^2
        # (and 2 v^2 log_inc, 2 v^2 log_int), summed over the contiguous segments
        us = [v, v * d.log_inc, v * li] if deriv else [v]
        cols = [u * p for u in us for p in (1.0, self.x, self.x * self.x)]
        vv = v * v
        cols += [vv] + ([2.0 * vv * d.log_inc, 2.0 * vv * li] if deriv else [])
        S = segment_sums(np.stack(cols), d.starts, d.lengths)
        beta_all = [np.einsum("jpq,jq->jp", self.ginv, S[:, 3 * i : 3 * i + 3]) for i in range(len(us))]
        A0 = S[:, 3 * len(us)]
        if not deriv:
            return beta_all[0], A0, None
        dA0 = (S[:, 3 * len(us) + 1], S[:, 3 * len(us) + 2])
        return beta_all[0], A0, ((beta_all[1], beta_all[2]), dA0, v)


def segment_sums(X: NDArray[np.float64], starts: NDArray[np.int64], lengths: NDArray[np.int64]):
    """``(k, q)``: the sums of each row of ``X`` ``(q, m)`` over each contiguous segment (``starts``,
    ``lengths``; segments follow each other without gaps, as in a
    :class:`~tlsnoise.noise.sources.data.SourceData`)."""
    if lengths.size and lengths.min() > 0:
        return np.add.reduceat(X, starts, axis=1).T
    seg = np.repeat(np.arange(lengths.size), lengths)
    return np.stack([np.bincount(seg, x, lengths.size) for x in X], axis=1)


def pair_coefficients(b1: NDArray[np.float64], b2: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``(k, 6)`` weights of the six lag-product tables (:data:`PAIRS`) for the auto product of
    ``b1`` (``b2`` None) or the symmetric cross product of ``b1`` and ``b2`` (quadratic coefficients
    ``(k, 3)``)."""
    if b2 is None:
        out = np.empty((b1.shape[0], 6))
        for m, (p, q) in enumerate(PAIRS):
            out[:, m] = b1[:, p] * b1[:, q] * (1.0 if p == q else 2.0)
        return out
    out = np.empty((b1.shape[0], 6))
    for m, (p, q) in enumerate(PAIRS):
        out[:, m] = 2.0 * b1[:, p] * b2[:, q] if p == q else 2.0 * (b1[:, p] * b2[:, q] + b2[:, p] * b1[:, q])
    return out


def _poly_lag_products(n: int) -> NDArray[np.float64]:
    """``(6, n)``: ``P_pq(tau) = sum_u x_{u+tau}^p x_u^q`` (symmetrised for ``p != q``, halved so that
    :func:`pair_coefficients` weights it), times the lag weights, divided by ``2 pi n``."""
    half = max(n - 1, 1) / 2.0
    x = (np.arange(n) - half) / half
    powers = np.stack([np.ones(n), x, x * x])
    out = np.empty((6, n))
    for m, (p, q) in enumerate(PAIRS):
        out[m] = _xcorr(powers[p], powers[q]) / 2.0
    return out * _lag_weights(n) / (TWO_PI * n)
