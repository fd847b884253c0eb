"""Gauss-Helmert plane fit (docs/method.md, steps 2-6; Neitzel 2010; Lenzmann & Lenzmann 2004).

Parameters ``x = (n, d)`` with ``n^T n = 1``; one condition per point (Eq. 1 of Kermarrec & Hartmann
2021) ``g_i = n^T P(l_i) - d = 0`` where ``l_i`` are polar ``(r, phi, lam)`` observations (Eq. 2) or
Cartesian ones.  Rigorous iteration: at the current adjusted observations ``l~ = l + v``

    A_i = [P(l~_i)^T, -1],  B_i = n^T dP/dl(l~_i),  w_i = g_i(l~_i, x) - B_i v_i,  M = B Q B^T
    [A^T M^-1 A  C^T] [dx]   [-A^T M^-1 w]
    [C           0  ] [k ] = [1 - n^T n  ],   C = [2 n^T, 0]
    v = -Q B^T M^-1 (A dx + w);  x += dx

until ``|dx| < tol`` (relative) or ``max_iter`` iterations, starting from orthogonal regression.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from .covariance import ObservationCovariance, PointCovariance
from .polar import polar_jacobian, polar_to_cartesian

__all__ = ["PlaneFit", "fit_plane_ghm", "orthogonal_regression"]


@dataclass(frozen=True)
class PlaneFit:
    """Result of a Gauss-Helmert plane fit.

    Attributes
    ----------
    normal, d
        Unit normal (pointing away from the scanner, ``d >= 0``) and distance of the plane.
    residuals
        ``(m, 3)`` residuals of the observations, in their own kind (polar: ``v_r, v_phi, v_lam``).
    kind
        ``"polar"`` or ``"cartesian"``.
    sigma0_2
        A posteriori variance factor ``v^T Q^-1 v / (m - 3)``.
    redundancy
        ``m - 3``.
    cov_apriori, cov_aposteriori
        ``4 x 4`` covariance of ``(n, d)`` (top-left block of the inverse bordered normal matrix; rank 3
        because of ``n^T n = 1``), and ``sigma0_2`` times it.
    iterations, converged
        Iterations used and whether ``|dx|`` fell below the tolerance.
    """

    normal: NDArray[np.float64]
    d: float
    residuals: NDArray[np.float64]
    kind: str
    sigma0_2: float
    redundancy: int
    cov_apriori: NDArray[np.float64]
    cov_aposteriori: NDArray[np.float64]
    iterations: int
    converged: bool
    cov_lines: NDArray[np.float64] | None = None  # N of the per-line weights when cov_apriori adds
    # the covariance across lines (the continuous time model, tlsnoise.model.across)

    @property
    def N_lines(self) -> NDArray[np.float64]:
        """The inverse normal matrix of the fit's weights (``cov_apriori`` under lines independent)."""
        return self.cov_lines if self.cov_lines is not None else self.cov_apriori

    @property
    def sigma0(self) -> float:
        return float(np.sqrt(self.sigma0_2))

    def sigma0_ci95(self) -> tuple[float, float]:
        """95 % interval of ``sigma0`` when the prior model is right and the residuals independent:
        ``sigma0^2 ~ chi2(f) / f`` with ``f`` the redundancy (Koch 1999, test of the variance factor).
        Correlated noise widens the true interval; a ``sigma0`` far outside it still says that the
        prior's scale is off."""
        from scipy.special import chdtri

        f = max(int(self.redundancy), 1)
        return float(np.sqrt(chdtri(f, 0.975) / f)), float(np.sqrt(chdtri(f, 0.025) / f))

    @property
    def params(self) -> NDArray[np.float64]:
        return np.concatenate([self.normal, [self.d]])


def orthogonal_regression(points: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """Total-least-squares plane: the eigenvector of the smallest eigenvalue of the centred scatter.

    Returns ``(n, d)`` with ``d >= 0``.
    """
    p = np.asarray(points, float)
    if p.shape[0] < 3:
        raise TlsnoiseError(f"a plane needs at least 3 points, got {p.shape[0]}", field="points")
    c = p.mean(axis=0)
    q = p - c
    evals, evecs = np.linalg.eigh(q.T @ q)
    if evals[1] <= 1e-12 * max(evals[2], 1e-300):
        raise TlsnoiseError("the points are (nearly) collinear: no plane is defined", field="points")
    n = evecs[:, 0]
    d = float(n @ c)
    if d < 0:
        n, d = -n, -d
    return n, d


def _model(kind: str, l: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    if kind == "polar":
        return polar_to_cartesian(l[:, 0], l[:, 1], l[:, 2]), polar_jacobian(l[:, 0], l[:, 1], l[:, 2])
    return l, None


def condition_rows(kind: str, l: NDArray[np.float64], n: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Points ``P(l)`` and condition rows ``B = n^T dP/dl`` ``(m, 3)``, without the ``(m, 3, 3)`` Jacobians.

    Polar (Eq. 2): ``B_r = n . (s_phi c_lam, s_phi s_lam, c_phi)``,
    ``B_phi = r (n_x c_phi c_lam + n_y c_phi s_lam - n_z s_phi)``,
    ``B_lam = r s_phi (n_y c_lam - n_x s_lam)``; Cartesian: ``B = n``.
    """
    if kind == "cartesian":
        return l, np.broadcast_to(n, l.shape)
    r, phi, lam = l[:, 0], l[:, 1], l[:, 2]
    sp, cp, sl, cl = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
    ux, uy = sp * cl, sp * sl
    P = np.empty_like(l)
    np.multiply(r, ux, out=P[:, 0])
    np.multiply(r, uy, out=P[:, 1])
    np.multiply(r, cp, out=P[:, 2])
    B = np.empty_like(l)
    B[:, 0] = n[0] * ux + n[1] * uy + n[2] * cp
    B[:, 1] = r * (cp * (n[0] * cl + n[1] * sl) - n[2] * sp)
    B[:, 2] = r * sp * (n[1] * cl - n[0] * sl)
    return P, B


def _fit_independent(l, var, kind, n, d, tol, max_iter, chunk):
    """The Gauss-Helmert iteration for independent points with diagonal cofactors, in blocks of points.

    ``M`` is diagonal, so the normal equations are sums over points: each iteration accumulates
    ``A^T M^-1 A`` and ``A^T M^-1 w`` block by block, then updates the residuals block by block.
    Memory: the observations, their residuals and the blocks' linearisation (8 numbers per point,
    computed once per iteration for both passes).
    """
    m = l.shape[0]
    v = np.zeros_like(l)
    K = np.zeros((5, 5))
    converged = False
    it = 0
    s02_num = 0.0

    def blocks():
        for a in range(0, m, chunk):
            b = min(m, a + chunk)
            q = var if var.ndim == 1 else var[a:b]
            yield a, b, q

    def linearise(a, b, q, n, d):
        lt = l[a:b] + v[a:b]
        P, B = condition_rows(kind, lt, n)
        w = P @ n - d - np.einsum("mj,mj->m", B, v[a:b])
        M = np.einsum("mj,mj->m", B * B, np.broadcast_to(q, B.shape))
        return P, B, w, M

    for it in range(1, max_iter + 1):  # noqa: B007 - reported
        N = np.zeros((4, 4))
        u = np.zeros(4)
        # the linearisation of each block, kept for the residuals' update at the same point
        lin = []
        for a, b, q in blocks():
            P, B, w, M = linearise(a, b, q, n, d)
            lin.append((P, B, w, M))
            A = np.hstack([P, -np.ones((b - a, 1))])
            MiA = A / M[:, None]
            N += A.T @ MiA
            u += MiA.T @ w
        K[:4, :4] = N
        K[4, :3] = K[:3, 4] = 2.0 * n
        K[4, 3] = K[3, 4] = K[4, 4] = 0.0
        rhs = np.concatenate([-u, [1.0 - n @ n]])
        try:
            sol = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:
            raise TlsnoiseError("singular normal equations: the points do not define a plane") from None
        dx = sol[:4]
        s02_num = 0.0
        for (a, b, q), (P, B, w, M) in zip(blocks(), lin, strict=True):
            Adxw = P @ dx[:3] - dx[3] + w
            k = Adxw / M
            v[a:b] = -np.broadcast_to(q, B.shape) * B * k[:, None]
            s02_num += float(k @ Adxw)
        n = n + dx[:3]
        d = d + dx[3]
        if np.max(np.abs(dx)) < tol * max(1.0, abs(d)):
            converged = True
            break
    return n, d, v, K, s02_num, it, converged


def fit_plane_ghm(
    observations: ArrayLike,
    Q: ArrayLike | ObservationCovariance,
    kind: str = "polar",
    x0: tuple[ArrayLike, float] | None = None,
    tol: float = 1e-12,
    max_iter: int = 50,
    chunk: int = 1 << 18,
) -> PlaneFit:
    """Fit a plane by the Gauss-Helmert model.

    Parameters
    ----------
    observations
        ``(m, 3)``: polar ``(r, phi, lam)`` [m, rad] or Cartesian ``(x, y, z)`` [m].
    Q
        Cofactor (a priori covariance) of the observations: ``(3,)`` / ``(m, 3)`` variances,
        ``(3, 3)`` / ``(m, 3, 3)`` blocks, or any :class:`~tlsnoise.geometry.covariance.ObservationCovariance`
        (for example a fully populated model per scanning line).
    kind
        ``"polar"`` or ``"cartesian"``.
    x0
        Start ``(n, d)``; default: orthogonal regression of the Cartesian points.
    tol, max_iter
        Stop when ``max |dx| < tol * max(1, |x|)`` or after ``max_iter`` iterations.
    chunk
        Points per block when the points are independent with diagonal cofactors (``(3,)`` or
        ``(m, 3)`` variances): the normal equations are then accumulated block by block, and no
        ``(m, 3, 3)`` array is formed.
    """
    if kind not in ("polar", "cartesian"):
        raise TlsnoiseError(f"kind must be 'polar' or 'cartesian', got {kind!r}", field="kind")
    l = np.asarray(observations, float)
    if l.ndim != 2 or l.shape[1] != 3:
        raise TlsnoiseError(f"observations must have shape (m, 3), got {l.shape}", field="observations")
    m = l.shape[0]
    if m < 4:
        raise TlsnoiseError(f"a plane fit needs at least 4 points, got {m}", field="observations")
    if not np.isfinite(l).all():
        raise TlsnoiseError("non-finite observations", field="observations")
    cov = Q if hasattr(Q, "solve_M") else PointCovariance(Q, m)
    if x0 is None:
        n, d = orthogonal_regression(condition_rows(kind, l, np.zeros(3))[0])
    else:
        n, d = np.asarray(x0[0], float).copy(), float(x0[1])
    if isinstance(cov, PointCovariance) and cov.diag is not None:
        var = np.asarray(Q, float) if not hasattr(Q, "solve_M") else cov.variances()
        n, d, v, K, s02_num, it, converged = _fit_independent(l, var, kind, n, d, tol, max_iter, chunk)
        return _result(n, d, v, K, s02_num, m, kind, it, converged)
    v = np.zeros_like(l)
    from ..progress import reporter

    rep = reporter()
    rep.start("adjustment", total=max_iter, unit="iterations")
    converged = False
    K = np.zeros((5, 5))
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - reported
        rep.advance(1)
        lt = l + v
        P, J = _model(kind, lt)
        A = np.hstack([P, -np.ones((m, 1))])
        B = np.einsum("k,mkj->mj", n, J) if J is not None else np.broadcast_to(n, (m, 3)).copy()
        w = P @ n - d - np.einsum("mj,mj->m", B, v)
        MiA = cov.solve_M(B, A)
        Miw = cov.solve_M(B, w)
        K[:4, :4] = A.T @ MiA
        K[4, :3] = K[:3, 4] = 2.0 * n
        K[4, 3] = K[3, 4] = 0.0
        K[4, 4] = 0.0
        rhs = np.concatenate([-(A.T @ Miw), [1.0 - n @ n]])
        try:
            sol = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:
            raise TlsnoiseError("singular normal equations: the points do not define a plane") from None
        dx = sol[:4]
        Adxw = A @ dx + w
        k = cov.solve_M(B, Adxw)
        v = -cov.qbt(B, k)
        n = n + dx[:3]
        d = d + dx[3]
        if np.max(np.abs(dx)) < tol * max(1.0, abs(d)):
            converged = True
            break
    return _result(n, d, v, K, float(k @ Adxw), m, kind, it, converged)


def _result(n, d, v, K, s02_num, m, kind, it, converged) -> PlaneFit:
    cov_x = np.linalg.inv(K)[:4, :4]
    if d < 0:
        n, d = -n, -d
    red = m - 3
    # v^T Q^-1 v = k^T B Q B^T k = k^T M k = k^T (A dx + w): no inverse of Q needed
    s02 = s02_num / red
    return PlaneFit(
        normal=n,
        d=float(d),
        residuals=v,
        kind=kind,
        sigma0_2=float(s02),
        redundancy=red,
        cov_apriori=cov_x,
        cov_aposteriori=s02 * cov_x,
        iterations=it,
        converged=converged,
    )
