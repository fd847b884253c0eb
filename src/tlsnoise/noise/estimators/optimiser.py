"""The optimiser of the profile-Whittle engine, for a whole batch of series at once.

A grid search (:func:`grid_start`: one matrix product against a precomputed table of shapes, so the
start is the global optimum of the grid), then :func:`levenberg_marquardt`: Fisher scoring damped
by Levenberg-Marquardt with box constraints, each step computed for every unfinished series in one
vectorised pass (Nocedal & Wright 2006, Sec. 10.3; the Whittle Fisher information as the Gauss-Newton
matrix).  :func:`fit_coloured` chains them with the inference of
:func:`tlsnoise.noise.estimators.inference.finish_fit`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .batching import Spectra, spectra_flags
from .inference import evaluate, finish_fit
from .results import Flag, WhittleFit
from .shapes import Shape, U


def _centred(S: Spectra, a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` minus its mean over the valid frequencies, zero on the padding (in place)."""
    if S.mask is None:
        a -= (a.sum(axis=-1) / S.m)[:, None]
        return a
    a *= S.mask  # the same products as S.masked, in place
    a -= (a.sum(axis=-1) / S.m)[:, None]
    a *= S.mask
    return a


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("bm,bm->b", a, b)


def scores(S: Spectra, g, dg, s, q, sig2, rho, mixture):
    """Gradient of the profile objective and reduced Fisher information for (rho, p).

    With ``D = d log s / d(rho, p)`` (``d_rho = (g - U)/s``, ``d_p = rho g'/s``) and its version
    ``Dc`` centred over the frequencies, the gradient is ``sum D (1 - q/sigma^2) = -sum Dc q / sigma^2``
    (the weights ``1 - q/sigma^2`` sum to zero) and ``F = sum Dc Dc^T``.
    """
    e = _centred(S, dg / s)  # d_p / rho, centred
    isig = 1.0 / sig2
    if not mixture:
        return (-rho * _dot(e, q) * isig)[:, None], (rho * rho * _dot(e, e))[:, None, None]
    d = _centred(S, (g - U) / s)
    B = g.shape[0]
    grad = np.empty((B, 2))
    grad[:, 0] = -_dot(d, q) * isig
    grad[:, 1] = -rho * _dot(e, q) * isig
    F = np.empty((B, 2, 2))
    F[:, 0, 0] = _dot(d, d)
    F[:, 0, 1] = F[:, 1, 0] = rho * _dot(d, e)
    F[:, 1, 1] = rho * rho * _dot(e, e)
    return grad, F


def fit_coloured(
    S: Spectra, shape: Shape, mixture: bool, tol: float = 1e-7, max_iter: int = 200
) -> WhittleFit:
    """Fit ``sigma^2 [(1-rho) U + rho g_p]`` (``mixture``) or ``sigma^2 g_p`` to a batch of spectra."""
    B = S.I.shape[0]
    flags, ok = spectra_flags(S)
    model = ("wn+" if mixture else "") + ("fgn" if shape.param == "H" else "powerlaw")
    nanv = np.full(B, np.nan)
    rho = np.where(ok, 1.0, np.nan)
    p = nanv.copy()
    iters = np.zeros(B, np.int64)
    idx_ok = np.flatnonzero(ok)
    if idx_ok.size:
        Su = S.take(idx_ok)
        r0, p0 = grid_start(Su, shape, mixture)
        r1, p1, it, conv = levenberg_marquardt(Su, shape, mixture, r0, p0, tol, max_iter)
        rho[idx_ok], p[idx_ok], iters[idx_ok] = r1, p1, it
        flags[idx_ok[~conv]] |= int(Flag.NOT_CONVERGED)
    est, se, nll = finish_fit(S, shape, mixture, rho, p, ok, flags)
    return WhittleFit(
        model,
        shape.param,
        S.n.copy(),
        S.m.astype(np.int64),
        est,
        se,
        nll,
        3 if mixture else 2,
        flags,
        iters,
        {"shape": shape.name, "bounds": [shape.lo, shape.hi]},
    )


GRID_ARRAYS = 5  # float64 arrays of a block of the start-grid table alive at once (s, log s, 1/s, ...)


def grid_start(S: Spectra, shape: Shape, mixture: bool, max_elements: int | None = None):
    """Best point of the start grid for every series.

    The table of shapes is evaluated once per batch at ``S.w_ref``: exactly the series' frequencies
    for equal lengths, the frequencies of length ``2M + 1`` for a padded bucket (at most 1/8 apart
    from each series' own; the start only has to fall into the right basin, the refinement uses the
    exact frequencies).  ``sum_k log s_k`` over each series' ``m`` frequencies comes from a
    cumulative sum of the table.
    """
    P = shape.grid
    rhos = np.linspace(0.0, 1.0, 21) if mixture else np.array([1.0])
    M = S.w_ref.size
    K = rhos.size * P.size
    B = S.I.shape[0]
    L = np.empty((B, K))
    mi = S.m.astype(np.int64) - 1
    # the table is at the series' own frequencies (equal lengths, pooled): plain sums; a padded bucket
    # takes each series' partial sum of the table
    exact = S.w_ref is S.w and S.mask is None
    # objective at every grid point for all series: one matrix product per block of grid points,
    # blocks small enough that the (points x frequencies) table stays bounded (pooled fits are long)
    if max_elements is None:  # 20 M elements, or what a quarter of the memory budget holds
        from ...memory import budget

        max_elements = min(20_000_000, budget() // (4 * 8 * GRID_ARRAYS))
    per = max(1, max_elements // max(M, 1))
    for ks, inv_sT, logs in _grid_table(S, shape, mixture, rhos, per, exact):
        logsum = logs[None, :] if exact else logs[:, mi].T
        L[:, ks] = S.m[:, None] * np.log((S.I @ inv_sT) / S.m[:, None]) + logsum
    if mixture:
        # at rho = 0 the shape parameter is free; start from the best p at the next rho instead
        npar = P.size
        best = np.argmin(L, axis=1)
        ir, ip = np.divmod(best, npar)
        at0 = ir == 0
        if at0.any():
            ip[at0] = np.argmin(L[at0, npar : 2 * npar], axis=1)
            ir[at0] = 1
        return rhos[ir], P[ip]
    best = np.argmin(L, axis=1)
    return np.ones(B), P[best]


def _grid_table(S: Spectra, shape: Shape, mixture: bool, rhos, per: int, exact: bool):
    """Blocks ``(grid indices, (1/s)^T, sum or cumulative sum of log s)`` of the start-grid table.

    The table depends only on the shape and ``S.w_ref``; batches that share their frequencies share
    it through ``S.cache`` (when it is small), so it is built once per length, not once per batch.
    """
    key = f"shared:grid:{shape.name}:{shape.lo}:{shape.hi}:{int(mixture)}:{int(exact)}"
    if key in S.cache:
        return S.cache[key]
    P = shape.grid
    G, _ = shape.values(S.w_ref, S.n_shared, P[:, None])  # (n_p, M)
    K = rhos.size * P.size
    blocks = _grid_blocks(G, P, rhos, per, exact)
    if K * G.shape[-1] <= 1 << 21:
        S.cache[key] = list(blocks)
        return S.cache[key]
    # a long series: the blocks are made one at a time as they are used (the whole table of a pooled
    # fit of 10^6 samples took 5 GB)
    return blocks


def _grid_blocks(G, P, rhos, per: int, exact: bool):
    K = rhos.size * P.size
    for k0 in range(0, K, per):
        ks = np.arange(k0, min(K, k0 + per))
        ir, ip = np.divmod(ks, P.size)
        s = (1.0 - rhos[ir])[:, None] * U + rhos[ir][:, None] * G[ip]
        logs = np.log(s).sum(axis=-1) if exact else np.cumsum(np.log(s), axis=-1)
        yield ks, np.ascontiguousarray((1.0 / s).T), logs


def levenberg_marquardt(S: Spectra, shape: Shape, mixture: bool, rho, p, tol, max_iter):
    """Minimise the profile Whittle objective for every series of the batch at once.

    Fisher scoring damped by Levenberg-Marquardt (Nocedal & Wright 2006, Sec. 10.3): the step solves
    ``(F + mu diag F) delta = -g`` with ``g`` the gradient and ``F`` the Fisher information of the
    profile objective (:func:`scores`), clipped to the box ``[0, 1] x [shape.lo, shape.hi]``; a
    parameter at a bound whose gradient points outwards is held (its row and column of ``F`` replaced
    by the identity).  ``mu`` is divided by 5 after an accepted step and multiplied by 10 after a
    rejected one; a series ends when its step is below ``tol`` or the objective gains less than
    ``1e-12`` relative, or when ``mu`` exceeds ``1e10`` (stuck).  Finished series leave the working set
    in batches (a twentieth of it, at least 8), so the vectorised passes shrink with the batch.

    Parameters
    ----------
    S
        The batch of periodograms.
    shape
        The coloured shape ``g_p``.
    mixture
        Fit ``(rho, p)`` of ``(1 - rho) U + rho g_p`` (else ``p`` of ``g_p`` alone, ``rho = 1``).
    rho, p
        ``(B,)`` start values (:func:`grid_start`).
    tol, max_iter
        Step tolerance and the most iterations per series.

    Returns
    -------
    rho, p, iterations, converged
        ``(B,)`` arrays."""
    B = S.I.shape[0]
    k = 2 if mixture else 1
    lo = np.array([0.0, shape.lo])[-k:]
    hi = np.array([1.0, shape.hi])[-k:]
    theta = np.stack([rho, p], axis=1)[:, -k:].copy()
    mu = np.full(B, 1e-3)
    done = np.zeros(B, bool)
    iters = np.zeros(B, np.int64)

    def unpack(th):
        return (th[:, 0], th[:, 1]) if mixture else (np.ones(th.shape[0]), th[:, 0])

    nll, sig2, g, dg, s, q = evaluate(S, shape, *unpack(theta))
    grad, F = scores(S, g, dg, s, q, sig2, unpack(theta)[0], mixture)
    # the working set: series still iterating plus a few finished ones, compacted (one copy of their
    # spectra) once a twentieth of it (and at least 8) has finished; finished series are evaluated and
    # ignored until then
    W, SW = np.arange(B), S
    for _ in range(max_iter):
        live = ~done[W]
        if not live.any():
            break
        a = W
        iters[a[live]] += 1
        th = theta[a]
        gr = grad[a].copy()
        Fa = F[a].copy()
        active = ((th <= lo + 1e-12) & (gr > 0)) | ((th >= hi - 1e-12) & (gr < 0))
        gr[active] = 0.0
        for j in range(k):
            aj = active[:, j]
            Fa[aj, j, :] = 0.0
            Fa[aj, :, j] = 0.0
            Fa[aj, j, j] = 1.0
        diag = np.einsum("bkk->bk", Fa)
        A = Fa + (mu[a][:, None] * (diag + 1e-12 * diag.max(axis=1, keepdims=True) + 1e-300))[
            :, :, None
        ] * np.eye(k)
        step = -np.linalg.solve(A, gr[:, :, None])[:, :, 0]
        new = np.clip(th + step, lo, hi)
        moved = np.max(np.abs(new - th), axis=1)
        # a step below the tolerance ends the series where it is, without evaluating the step
        tiny = live & (moved < tol)
        done[a[tiny]] = True
        live &= ~tiny
        n_live = np.count_nonzero(live)
        if n_live == 0:
            break
        if W.size - n_live >= max(8, W.size // 20):
            keep = np.flatnonzero(live)
            W, SW, live = W[keep], SW.take(keep), live[keep]
            a, th, new, moved = W, th[keep], new[keep], moved[keep]
        nll_n, sig2_n, g_n, dg_n, s_n, q_n = evaluate(SW, shape, *unpack(new))
        acc = live & (nll_n <= nll[a] + 1e-13 * np.abs(nll[a]))
        gain = nll[a] - nll_n
        conv = acc & ((moved < tol) | (gain < 1e-12 * np.maximum(np.abs(nll[a]), 1.0)))
        stuck = live & ~acc & (mu[a] > 1e10)
        if acc.any():
            gr_n, F_n = scores(SW, g_n, dg_n, s_n, q_n, sig2_n, unpack(new)[0], mixture)
            ai = a[acc]
            theta[ai] = new[acc]
            nll[ai] = nll_n[acc]
            grad[ai] = gr_n[acc]
            F[ai] = F_n[acc]
        mu[a] = np.where(acc, np.maximum(mu[a] / 5.0, 1e-12), np.where(live, mu[a] * 10.0, mu[a]))
        done[a[conv | stuck]] = True
    r1, p1 = unpack(theta)
    return r1.copy(), p1.copy(), iters, done
