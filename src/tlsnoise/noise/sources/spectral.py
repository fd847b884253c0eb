"""The locally stationary spectral model of the misclosures, the Whittle objective and its
Fisher scoring (damped, with box constraints)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from ..spectra import fgn_basis, fgn_sd_and_dH
from .data import SourceData
from .params import B_RANGE, DEBIAS_MAX_ENTRIES, DEBIAS_MAX_N, H_HI, H_LO, KAPPA_RANGE, NAMES, RHO_MAX, TWO_PI

# ---------------------------------------------------------------- spectral set-up


@dataclass
class Spectral:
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
    # segments with missing samples, by length: (their frequency rows, their masks); their rows get
    # the exact expected periodogram of the masked, centred segment (tlsnoise.noise.missing)
    gap_groups: tuple = ()

    def shape(self, H: float, deriv: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Unit-variance fGn(H) at every frequency row, and its H-derivative: the expected periodogram
        of the segment's length (debiased Whittle, Sykulski et al. 2019) for the segments of at most
        :data:`DEBIAS_MAX_N` samples, the spectral density for longer ones (where the leakage the
        debiasing corrects is small) and for ``debiased=False``; a segment with missing samples
        always gets its exact expected periodogram
        (:func:`tlsnoise.noise.missing.masked_expected_periodogram`), which the density does not
        approximate."""
        g = np.empty(self.omega.size)
        dg = np.empty(self.omega.size) if deriv else None
        long = self.long_rows
        if long.size:
            gl, dgl = fgn_sd_and_dH(self.omega[long], H, self.basis, deriv=deriv)
            g[long] = gl
            if deriv:
                dg[long] = dgl
        if self.M is not None:
            from ..acvf import fgn_acvf, fgn_acvf_dH

            lags = np.arange(self.M.shape[1])
            u = self.M @ fgn_acvf(H, lags)
            g[self.short_rows] = u[self.uidx]
            if deriv:
                dg[self.short_rows] = (self.M @ fgn_acvf_dH(H, lags))[self.uidx]
        if self.gap_groups:
            from ..acvf import fgn_acvf, fgn_acvf_dH
            from ..missing import masked_expected_periodogram

            for rows, grp in self.gap_groups:
                lags = np.arange(grp.n)
                g[rows] = masked_expected_periodogram(grp, np.atleast_2d(fgn_acvf(H, lags))).ravel()
                if deriv:
                    dg[rows] = masked_expected_periodogram(grp, np.atleast_2d(fgn_acvf_dH(H, lags))).ravel()
        return g, dg

    @classmethod
    def build(cls, data: SourceData, with_periodogram: bool = True, debiased: bool = True) -> Spectral:
        """The spectral set-up of ``data``: frequencies, periodograms (or only the coefficients
        when ``with_periodogram`` is false) and, ``debiased``, the expected-periodogram weights per
        segment length."""
        om, I, fs = [], [], []
        groups = []
        row = 0
        cont = data.span == data.lengths  # segments without missing samples
        for n in np.unique(data.lengths[cont]):
            segs = np.flatnonzero(cont & (data.lengths == n))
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
        gap_groups, gap_rows = [], []
        if not cont.all():
            from ..missing import mask_group

            pos = data.pos
            for n in np.unique(data.span[~cont]):
                segs = np.flatnonzero(~cont & (data.span == n))
                nf = (int(n) - 1) // 2
                if nf < 1:
                    continue
                obs = np.zeros((segs.size, int(n)))
                X = np.zeros((segs.size, int(n)))
                for j, sg in enumerate(segs):
                    sl = slice(data.starts[sg], data.starts[sg] + data.lengths[sg])
                    obs[j, pos[sl]] = 1.0
                    X[j, pos[sl]] = data.w[sl] - data.w[sl].mean()  # centred on the observed mean
                rows = np.arange(row, row + segs.size * nf)
                row += segs.size * nf
                gap_groups.append((rows, mask_group(obs)))
                om.append(np.tile(TWO_PI * np.arange(1, nf + 1) / n, segs.size))
                fs.append(np.repeat(segs, nf))
                if with_periodogram:
                    F = np.fft.rfft(X, axis=-1)[:, 1 : nf + 1]
                    I.append(((F.real**2 + F.imag**2) / (TWO_PI * obs.sum(axis=1)[:, None])).ravel())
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
        # segments with missing samples get the exact expectation of their masked, centred
        # periodogram (tlsnoise.noise.missing): a length few segments share as weight rows (a product
        # costs less than the FFTs' overhead), within the size cap; the others by FFT, all segments of
        # a length at once
        from ..estimators.joint import SMALL_GROUP
        from ..missing import periodogram_weights

        fft_groups = []
        for rows, grp in gap_groups:
            n, k = grp.n, grp.obs.shape[0]
            nf = (n - 1) // 2
            if k * nf * n > SMALL_GROUP or entries + k * nf * n > DEBIAS_MAX_ENTRIES:
                fft_groups.append((rows, grp))
                gap_rows.append(rows)
                continue
            entries += k * nf * n
            nmax = max(nmax, n)
            blocks.append((n, periodogram_weights(grp).reshape(k * nf, n)))
            short.append(rows)
            uidx.append(np.arange(n_u, n_u + k * nf))
            n_u += k * nf
        gap_groups = fft_groups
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
        for rows in gap_rows:
            mask[rows] = False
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
            tuple(gap_groups),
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


def spectrum(theta: NDArray[np.float64], sp: Spectral, deriv: bool = True):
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


def objective(S: NDArray[np.float64], I: NDArray[np.float64]) -> float:
    """Whittle ``-2 log L`` up to a constant: ``sum log S + I / S``."""
    return float(np.sum(np.log(S) + I / S))


def project(theta: NDArray[np.float64], active: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``theta`` clipped to the box of its free parameters (``active``)."""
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


def information(D: NDArray[np.float64], S: NDArray[np.float64], block: int = 1 << 16) -> NDArray:
    """Whittle Fisher information ``sum_k dS dS^T / S^2`` (in blocks of frequencies)."""
    p = D.shape[1]
    F = np.zeros((p, p))
    for a in range(0, S.size, block):
        Z = D[a : a + block] / S[a : a + block, None]
        F += Z.T @ Z
    return F


def fisher_scoring(theta0, active, sp: Spectral, max_iter: int = 200, tol: float = 1e-3):
    """Damped Fisher scoring on the active parameters (Levenberg-Marquardt in the coordinates scaled
    by the information's diagonal, steps projected on the bounds); stops when ``-2 log L`` falls by
    less than ``tol`` (absolute: likelihood units) in a step.  Returns ``theta, L, iterations,
    converged, S, dS``."""
    theta = project(theta0, active)
    S, D = spectrum(theta, sp)
    if not np.all(S > 0):
        raise TlsnoiseError("the start of the source fit gives a non-positive spectrum", field="sources")
    L = objective(S, sp.I)
    lam = 1e-3
    act = np.flatnonzero(active)
    it = 0
    converged = act.size == 0
    for it in range(1, max_iter + 1 if act.size else 1):  # noqa: B007 (returned)
        Da = D[:, act]
        G = Da.T @ ((S - sp.I) / (S * S))
        F = information(Da, S)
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
            t_new = project(t_new, active)
            S_new, _ = spectrum(t_new, sp, deriv=False)
            if np.all(S_new > 0):
                L_new = objective(S_new, sp.I)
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
        S, D = spectrum(theta, sp)
        if dL <= tol:
            converged = True
            break
    return theta, L, it, converged, S, D
