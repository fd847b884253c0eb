"""The scan as one process in time: the exact likelihood of the line sums under each time model.

Within a line both time models give the same covariance (the within-line Whittle likelihood of
:mod:`~tlsnoise.noise.sources.spectral` is theirs alike).  They differ across lines: with
``"lines_independent"`` the sums of two lines' misclosures are uncorrelated; with ``"continuous"``
each source's flicker part is one fGn in time over the scan, sample ``t = col P + row``
(``P`` the samples of one line period, ``T_line f_laser``: lines one mirror revolution apart, the
gaps between a target's passes real time gaps), and

    ``cov(S_j, S_k) = sum_s c_s sum_(i in j, i' in k) g_s,i g_s,i' gamma_Hs(t_i' - t_i)``
    ``+ c_x sum (g_phi,i g_lam,i' + g_lam,i g_phi,i') gamma_Hx(t_i' - t_i)``      (``j != k``)

with ``g_s`` the modulation of source ``s`` (its condition Jacobian, for the range times the range
model's factor).  The rows of a line are summed in at most :data:`MAX_BINS` bins (one bin where
the line spans under 2 % of ``P``: across lines ``gamma`` changes by ``(2 - 2H) span / P`` over
it).  The variance of a line's sum is the within-line model's own (``2 pi n E(0)``).

The plane fitted to the same points takes a level and slopes out of the line sums: the
likelihood is that of ``z = Q^T S``, ``Q`` an orthonormal basis of the sums that no plane (a
combination of each line's point count and its sums of columns and rows) reaches, ``z ~ N(0,
Q^T Sigma Q)``: ``-2 log L = log det + z^T (Q^T Sigma Q)^-1 z`` (up to a constant).  Targets are
independent of each other (they are seconds apart at most, but their modulations differ).
Targets of more than :data:`MAX_LINES` lines keep every ``g``-th line, and a line cut into
segments by gaps its longest segment (the likelihood of those sums, exact; the within-line
likelihood still uses every segment).

The time model is chosen by this likelihood at the within-line estimate (both models have the same
parameters), and the continuous model is then fitted with the within-line Whittle likelihood and
this term in one likelihood (:mod:`~tlsnoise.noise.sources.fit`).  The standardised ``z``
(``Q^T Sigma Q = C C^T``, ``C^-1 z``) is white under the model that describes the scan: its
Ljung-Box statistic tests the chosen model's adequacy across lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import linalg as sla
from scipy.special import chdtrc

from ..acvf import fgn_acvf, fgn_acvf_dH
from .across import ljung_box
from .data import SourceData
from .params import IDX, TWO_PI

__all__ = ["MAX_LINES", "LineSums", "MeansTerm", "TimeChoice"]

MAX_BINS = 4
BIN_FRACTION = 0.02  # a bin spans at most this share of a line period
MAX_LINES = 256
MIN_LINES = 10
SOURCES4 = ("r", "phi", "lam", "x")


@dataclass(frozen=True)
class LineSums:
    """One target's lines: their sums, the plane's complement, the binned modulations, the lags."""

    target: int
    seg: NDArray[np.int64]  # (L,) the segment kept of each line (its longest)
    S: NDArray[np.float64]  # (L,) sums of the misclosures
    Q: NDArray[np.float64]  # (L, L - 3) orthonormal complement of the plane's reach
    U: NDArray[np.float64]  # (L, 3) orthonormal basis of the plane's reach
    z: NDArray[np.float64]  # Q^T S
    point_bin: NDArray[np.int64]  # (m_t,) flat (line, bin) index of every point used
    point_idx: NDArray[np.int64]  # (m_t,) the points used (into data.w)
    nb: int
    lag_index: NDArray[np.int64]  # (nb, nb, L, L) index into ``lags`` (any for the same line)
    off: NDArray[np.float64]  # (L, L): 0 for a line with itself, 1 between lines
    lags: NDArray[np.float64]  # distinct lags in samples
    n_lines: int


def _complement(X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Orthonormal bases of the columns of ``X`` and of their complement (``(L, rank)``,
    ``(L, L - rank)``)."""
    U, sv, _ = np.linalg.svd(X, full_matrices=True)
    rank = int(np.sum(sv > 1e-10 * sv.max())) if sv.size else 0
    return U[:, :rank], U[:, rank:]


def line_sums(data: SourceData, samples_per_line: float, projected: bool = True) -> list[LineSums]:
    """Per target with at least :data:`MIN_LINES` lines (every ``g``-th one beyond
    :data:`MAX_LINES`): the :class:`LineSums` of the module docstring."""
    P = float(samples_per_line)
    seg_of = data.seg
    pos = data.pos if data.pos is not None else np.arange(data.m) - np.repeat(data.starts, data.lengths)
    row0 = data.row0 if data.row0 is not None else np.zeros(data.lengths.size, np.int64)
    rows = row0[seg_of] + pos
    out = []
    for t in np.unique(data.target):
        segs_t = np.flatnonzero(data.target == t)
        lid = data.line_id[segs_t]
        order = np.unique(lid)
        if order.size < MIN_LINES:
            continue
        g = max(1, math.ceil(order.size / MAX_LINES))
        kept = order[::g]
        # one segment per line, its longest: the variance of its sum is the within-line model's own
        # (two segments of one line would need their covariance at short lags)
        seg = np.array([(c := segs_t[lid == k])[int(np.argmax(data.lengths[c]))] for k in kept])
        cols = data.lines[seg].astype(np.int64)
        scans = data.scans[seg]
        if np.unique(scans).size > 1:
            # one target seen in several scans: the scans are independent; keep the first scan's lines
            first = scans == scans[0]
            seg, cols = seg[first], cols[first]
            if seg.size < MIN_LINES:
                continue
        L = seg.size
        pts = [np.arange(data.starts[s], data.starts[s] + data.lengths[s]) for s in seg]
        S = np.array([float(data.w[p].sum()) for p in pts])
        allp = np.concatenate(pts)
        r = rows[allp]
        span = int(r.max() - r.min()) + 1
        nb = int(min(MAX_BINS, max(1, math.ceil(span / max(BIN_FRACTION * P, 1.0)))))
        width = math.ceil(span / nb)
        line_of = np.repeat(np.arange(L), [p.size for p in pts])
        b = (r - r.min()) // width
        point_bin = line_of * nb + b
        # the plane's reach on the sums: each line's count, sum of columns, sum of rows
        n = np.array([p.size for p in pts], float)
        X = np.stack([n, n * cols, np.array([float(rows[p].sum()) for p in pts])], axis=1)
        X = X / np.maximum(np.abs(X).max(axis=0), 1e-300)
        U, Q = _complement(X) if projected else (np.zeros((L, 0)), np.eye(L))
        dc = (cols[None, :] - cols[:, None]).astype(float) * P  # (L, L): col_k - col_j
        dbin = (np.arange(nb)[None, :] - np.arange(nb)[:, None]) * width  # (b, b'): b' - b
        lagm = np.abs(dc[None, None, :, :] + dbin[:, :, None, None])
        same = cols[:, None] == cols[None, :]
        # the distinct lags between different lines (a line with itself: index 0, masked by ``off``)
        lags, inv = np.unique(np.where(same[None, None], lagm.max(), lagm), return_inverse=True)
        inv = inv.reshape(lagm.shape)
        off = (~same).astype(float)
        out.append(LineSums(int(t), seg, S, Q, U, Q.T @ S, point_bin, allp, nb, inv, off, lags, L))
    return out


def _binned_sum(Ga, Gc, acvf, idx, off) -> NDArray[np.float64]:
    """``U[j, k] = sum_(b, c) Ga[j, b] Gc[k, c] acvf[idx[b, c, j, k]]`` for ``j != k`` (0 on the
    diagonal: ``off``)."""
    nb = Ga.shape[1]
    U = np.zeros((Ga.shape[0], Gc.shape[0]))
    for b in range(nb):
        for c in range(nb):
            U += np.outer(Ga[:, b], Gc[:, c]) * acvf[idx[b, c]]
    return U * off


@dataclass
class MeansTerm:
    """``-2 log L`` of the line sums of every target under one time model, with its score and
    information in the source parameters ``theta`` (the within-line model's ``E(0)`` and ``dE(0)``
    give the variances of the sums)."""

    data: SourceData
    targets: list[LineSums]
    continuous: bool
    k0_rows: NDArray[np.int64]  # the design's k = 0 row of every segment
    n_obs: NDArray[np.float64]  # observed samples per segment
    lever: NDArray[np.float64]  # the within-line model's leverage factor of every row (1 - h at k = 0)
    samples_per_line: float = float("nan")  # the line period the sums were formed with [samples]

    @classmethod
    def build(cls, model, samples_per_line: float, continuous: bool) -> MeansTerm:
        des = model.design
        k0 = np.flatnonzero(des.k0)
        rows_of_seg = np.full(des.data.lengths.size, -1, np.int64)
        rows_of_seg[des.row_seg[k0]] = k0
        return cls(
            des.data,
            line_sums(des.data, samples_per_line, des.data.projected),
            continuous,
            rows_of_seg,
            des.n_obs,
            model.lever,
            float(samples_per_line),
        )

    @property
    def n_lines(self) -> int:
        return sum(t.n_lines for t in self.targets)

    def _modulations(self, theta: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        from .spectral import _range_factor

        d = self.data
        kappa, b = float(theta[IDX["kappa"]]), float(theta[IDX["b"]])
        gr = d.B[:, 0] * (_range_factor(d, kappa, b) if (kappa or b) else 1.0)
        return {"r": gr, "phi": d.B[:, 1], "lam": d.B[:, 2]}

    def _sigma(self, t: LineSums, theta, E, D, mods, deriv: bool):
        """``Sigma`` of one target's sums and (``deriv``) ``dSigma/dtheta`` ``(12, L, L)``."""
        L = t.n_lines
        # the diagonal: the within-line variances of the sums (one segment per line)
        seg = t.seg
        rows = self.k0_rows[seg]
        w = TWO_PI * self.n_obs[seg]
        Sig = np.diag(w * E[rows])
        dS = np.zeros((theta.size, L, L)) if deriv else None
        if deriv:
            dS[:, np.arange(L), np.arange(L)] = (w[:, None] * D[rows, :]).T
        if not self.continuous:
            return Sig, dS
        nb = t.nb
        G = {}
        for s, g in mods.items():
            Gs = np.bincount(t.point_bin, g[t.point_idx], L * nb).reshape(L, nb)
            G[s] = Gs
        H = {s: float(theta[IDX[f"H_{s}"]]) for s in ("r", "phi", "lam")}
        H["x"] = 0.5 * (H["phi"] + H["lam"])
        cvar = {s: float(theta[IDX[f"c_{s}"]]) for s in ("r", "phi", "lam")}
        cvar["x"] = float(theta[IDX["c_x"]])
        idx, off = t.lag_index, t.off
        for s in SOURCES4:
            if s == "x" and cvar["x"] == 0.0 and not deriv:
                continue
            a, c = ("phi", "lam") if s == "x" else (s, s)
            U = _binned_sum(G[a], G[c], fgn_acvf(H[s], t.lags), idx, off)
            if s == "x":
                U = U + U.T
            Sig = Sig + cvar[s] * U
            if deriv:
                dU = _binned_sum(G[a], G[c], fgn_acvf_dH(H[s], t.lags), idx, off)
                if s == "x":
                    dU = dU + dU.T
                    dS[IDX["H_phi"]] += 0.5 * cvar[s] * dU
                    dS[IDX["H_lam"]] += 0.5 * cvar[s] * dU
                    dS[IDX["c_x"]] += U
                else:
                    dS[IDX[f"H_{s}"]] += cvar[s] * dU
                    dS[IDX[f"c_{s}"]] += U
        return Sig, dS

    def evaluate(self, theta, E, D=None):
        """``(-2 log L, score of log L (12,), information (12, 12))`` (the last two ``None``
        without ``D``)."""
        mods = self._modulations(theta)
        deriv = D is not None
        n2 = 0.0
        p = theta.size
        score = np.zeros(p) if deriv else None
        info = np.zeros((p, p)) if deriv else None
        # E at k = 0 carries the plane's leverage (1 - h): here the projection Q does that
        E0 = E / self.lever
        D0 = D / self.lever[:, None] if deriv else None
        for t in self.targets:
            Sig, dS = self._sigma(t, theta, E0, D0, mods, deriv)
            # the likelihood of z = Q^T S in its restricted (REML) form: log det(Q^T Sigma Q) = log det
            # Sigma + log det(U^T Sigma^-1 U) and z^T (Q^T Sigma Q)^-1 z = S^T P S with P = Sigma^-1 -
            # Sigma^-1 U (U^T Sigma^-1 U)^-1 U^T Sigma^-1 (U, Q orthonormal bases of the plane's reach
            # and of its complement; Harville 1974), without forming Q^T Sigma Q
            try:
                C = sla.cho_factor(Sig, lower=True, check_finite=False)
                SiU = sla.cho_solve(C, t.U, check_finite=False)
                A = t.U.T @ SiU
                CA = sla.cho_factor(A, lower=True, check_finite=False) if A.size else None
            except (np.linalg.LinAlgError, ValueError):
                return math.inf, score, info
            Sis = sla.cho_solve(C, t.S, check_finite=False)
            Ps = Sis - (SiU @ sla.cho_solve(CA, t.U.T @ Sis, check_finite=False) if CA is not None else 0.0)
            logdet = 2.0 * float(np.sum(np.log(np.diag(C[0]))))
            if CA is not None:
                logdet += 2.0 * float(np.sum(np.log(np.diag(CA[0]))))
            n2 += logdet + float(t.S @ Ps)
            if deriv:
                Pm = sla.cho_solve(C, np.eye(t.n_lines), check_finite=False)
                if CA is not None:
                    Pm -= SiU @ sla.cho_solve(CA, SiU.T, check_finite=False)
                Ms = {}
                for k in range(p):
                    dk = dS[k]
                    dd = np.diag(dk)
                    if not np.any(dk != 0.0):
                        continue
                    # white variances move the diagonal only: P diag(d) without a matrix product
                    Ms[k] = Pm * dd[None, :] if not np.any(dk - np.diag(dd)) else Pm @ dk
                    score[k] += -0.5 * float(np.trace(Ms[k])) + 0.5 * float(Ps @ dk @ Ps)
                ks = list(Ms)
                for a_, i in enumerate(ks):
                    for j in ks[a_:]:
                        v = 0.5 * float(np.sum(Ms[i] * Ms[j].T))
                        info[i, j] += v
                        if j != i:
                            info[j, i] += v
        return n2, score, info

    def standardised(self, theta, E) -> list[NDArray[np.float64]]:
        """Per target ``C^-1 z``: white under the model (for the test of its adequacy)."""
        mods = self._modulations(theta)
        out = []
        E0 = E / self.lever
        for t in self.targets:
            Sig, _ = self._sigma(t, theta, E0, None, mods, False)
            Sq = t.Q.T @ Sig @ t.Q
            C = sla.cholesky(Sq, lower=True, check_finite=False)
            out.append(sla.solve_triangular(C, t.z, lower=True, check_finite=False))
        return out

    def adequacy(self, theta, E) -> dict[str, float]:
        """Ljung-Box of the standardised sums, summed over the targets: ``{"q", "lags", "p"}``."""
        Q, dof = 0.0, 0
        for e in self.standardised(theta, E):
            q, K, _, _ = ljung_box(e)
            Q += q
            dof += K
        return {"ljung_box": Q, "lags": dof, "p": float(chdtrc(dof, Q)) if dof else math.nan}


@dataclass(frozen=True)
class TimeChoice:
    """The time model chosen by the likelihood of the line sums at the within-line estimate."""

    model: str
    neg2loglik: dict[str, float]
    samples_per_line: float | None
    n_lines: int
    note: str = ""
    optima: dict = field(default_factory=dict)  # each model's optimum (spectral.Optimum) when chosen

    @property
    def continuous(self) -> bool:
        return self.model == "continuous"

    def to_dict(self) -> dict:
        f = lambda v: v if v is not None and math.isfinite(v) else None  # noqa: E731
        return {
            "model": self.model,
            "samples_per_line": self.samples_per_line,
            "neg2loglik": {k: f(v) for k, v in self.neg2loglik.items()},
            "n_lines": self.n_lines,
            "chosen_by": "likelihood: within-line spectra and line sums, each time model at its optimum "
            "(the same parameters in both)",
            "note": self.note,
        }
