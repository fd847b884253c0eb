"""Profile-likelihood intervals of the source model's ``sigma``, ``R`` and ``H``.

The delta-method (Wald) intervals assume a likelihood that is quadratic in each parameter out to
two standard errors.  Along the ridge of the range's ``sigma``, ``R`` and ``H`` (correlations
0.93-0.96 over seeds of the default panel) it is not: towards low ``H`` the flicker looks like
white noise and ``-2 log L`` is flat (one seed: 0.06 units from ``H`` = 0.906 to 0.90, 3.05 to
0.95), towards ``H`` = 1 it is steep.  A seed whose optimum falls on the flat side gets a small
``sigma`` with a Wald interval that misses the truth by five of its standard errors
(docs/validation_intervals.md).  The profile interval of a parameter ``psi`` is the set where

``D(psi) = -2 log L_p(psi) + 2 log L(theta_hat) <= q^2``,

``L_p`` the likelihood maximised over every other parameter with ``psi`` held (Venzon & Moolgavkar
1988; Pawitan 2001, Sec. 9.2), ``q`` the quantile of the Wald interval (1.96, or t's with ``G - 1``
degrees of freedom for few lines).  It follows the ridge wherever it bends.

Two adjustments keep it at least as wide as what the fit reports otherwise:

* the cluster-robust variance (lines the units) where it exceeds the model-based one: the
  deviance is scaled by ``min(1, se_model^2 / se_robust^2)`` (the scalar case of the adjusted
  profile likelihood, Chandler & Bate 2007, Sec. 3; Royall 1986);
* the approximation's systematic SE of ``H`` (:data:`~tlsnoise.noise.sources.params.SYSTEMATIC_SE`)
  is added in quadrature to each half-width.

The profile in ``sigma`` or ``R`` holds a combination of the internal parameters (the variances
``a = sigma^2 (1 - R)``, ``c = sigma^2 R``): the scoring here runs in the coordinates
``(v = a + c, R)`` of the profiled source, where holding either is holding a coordinate.
Each end is found by a secant on the signed root ``sign(psi - psi_hat) sqrt(D)`` (close to
linear in ``log sigma``, ``R`` and ``H``), from the Wald end, each point warm-started from the last.

References
----------
Venzon, D. J., & Moolgavkar, S. H. (1988). A method for computing profile-likelihood-based
confidence intervals. Applied Statistics 37(1), 87-94.

Pawitan, Y. (2001). In All Likelihood: Statistical Modelling and Inference Using Likelihood.
Oxford University Press.

Chandler, R. E., & Bate, S. (2007). Inference for clustered data using the independence
loglikelihood. Biometrika 94(1), 167-183.

Royall, R. M. (1986). Model robust confidence intervals using maximum likelihood estimators.
International Statistical Review 54(2), 221-226.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .params import H_HI, H_LO, IDX, SOURCES, SYSTEMATIC_SE
from .spectral import _binding, project

METHOD = (
    "profile likelihood: D(psi) <= q^2 (q the Wald interval's quantile), the deviance scaled by "
    "min(1, se_model^2 / se_robust^2), H's systematic SE added in quadrature"
)
ROOT_TOL = 0.02  # |signed root - q| at which an end is accepted
BOX = {"sigma": (0.0, math.inf), "R": (0.0, 1.0), "H": (H_LO, H_HI)}  # where each can be held
MAX_EVALS = 5  # profile fits per end at most
FIT_ITER = 60  # scoring steps of one profile fit at most
FIT_TOL = 1e-3  # its convergence, units of -2 log L


@dataclass(frozen=True)
class Profile:
    """A point of the profile: ``-2 log L`` with ``name`` of ``source`` held, and the coordinates
    (:func:`to_coords`) it was reached at (the warm start of the next)."""

    neg2loglik: float
    u: NDArray[np.float64]
    iterations: int


def to_coords(theta: NDArray[np.float64], s: str) -> NDArray[np.float64]:
    """``theta`` with source ``s``'s ``(a, c)`` replaced by ``(v = a + c, R = c / v)``."""
    u = theta.copy()
    ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
    v = theta[ia] + theta[ic]
    u[ia], u[ic] = v, (theta[ic] / v if v > 0 else 0.0)
    return u


def from_coords(u: NDArray[np.float64], s: str) -> NDArray[np.float64]:
    """The inverse of :func:`to_coords`."""
    t = u.copy()
    ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
    t[ia], t[ic] = u[ia] * (1.0 - u[ic]), u[ia] * u[ic]
    return t


def _jacobian(u: NDArray[np.float64], s: str) -> NDArray[np.float64]:
    """``d theta / d u`` (identity but for source ``s``'s variances)."""
    J = np.eye(u.size)
    ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
    v, R = u[ia], u[ic]
    J[ia, ia], J[ia, ic], J[ic, ia], J[ic, ic] = 1.0 - R, -v, R, v
    return J


def _project(u: NDArray[np.float64], s: str, held: int) -> NDArray[np.float64]:
    """``u`` within the box (R in [0, 1], the rest by :func:`project`), the held coordinate kept."""
    ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
    w = u.copy()
    w[ia] = max(w[ia], 0.0)
    w[ic] = min(max(w[ic], 0.0), 1.0)
    out = to_coords(project(from_coords(w, s)), s)
    out[held] = u[held]
    return out


def profile_fit(model: Any, u0: NDArray[np.float64], free: NDArray[np.bool_], s: str, held: int) -> Profile:
    """Maximise ``log L`` with one coordinate held: the damped Fisher scoring of
    :func:`~tlsnoise.noise.sources.spectral.fisher_scoring` with the chain rule ``D J``.

    Parameters
    ----------
    model
        The likelihood (:class:`~tlsnoise.noise.sources.spectral.SpectralModel`, or anything with its
        ``evaluate``, ``neg2loglik``, ``score``, ``information`` and ``extra``).
    u0
        The start in the coordinates of :func:`to_coords` of source ``s``, the held one at its value.
    free
        The fit's free parameters (:data:`~tlsnoise.noise.sources.params.NAMES` order; ``a_s`` and
        ``c_s`` stand for ``v`` and ``R`` of ``s``).
    s
        The profiled source.
    held
        The index of the held coordinate (``a_s``: ``v = sigma^2``, ``c_s``: ``R``, ``H_s``: ``H``).

    Returns
    -------
    Profile
        ``-2 log L`` at the constrained maximum, where it is, and the steps it took (at most
        :data:`FIT_ITER`; stops when a step gains less than :data:`FIT_TOL`).
    """
    model._range_free = tuple(n for n in ("kappa", "b") if free[IDX[n]])
    ia, ic = IDX[f"a_{s}"], IDX[f"c_{s}"]
    act = np.flatnonzero(free & (np.arange(free.size) != held))
    u = _project(u0, s, held)

    def at(u_: NDArray[np.float64], deriv: bool = True):
        t = from_coords(u_, s)
        E, D = model.evaluate(t, deriv=deriv)
        if not np.all(E > 0):
            return None, None, math.inf, t
        return E, D, model.neg2loglik(E) + model.extra(t, E)[0], t

    E, D, L, t = at(u)
    if E is None:
        return Profile(math.inf, u, 0)
    lam, it = 1e-3, 0
    while it < FIT_ITER:
        it += 1
        J = _jacobian(u, s)[:, act]
        Du = D @ J
        G = model.score(E, Du)
        _, x_score, x_info = model.extra(t, E, D)
        if x_score is not None:
            G = G + J.T @ x_score
        bind = _binding(t, act, G)
        for k, i in enumerate(act):  # the profiled source's (v, R): their own bounds
            if i == ia:
                bind[k] = u[ia] <= 0.0 and G[k] < 0
            elif i == ic:
                bind[k] = (u[ic] <= 0.0 and G[k] < 0) or (u[ic] >= 1.0 and G[k] > 0)
        keep = ~bind
        if not keep.any():
            break
        idx, G = act[keep], G[keep]
        F = model.information(E, Du[:, keep])
        if x_info is not None:
            F = F + J[:, keep].T @ x_info @ J[:, keep]
        sc = np.sqrt(np.diag(F))
        sc[sc == 0] = 1.0
        Fs, Gs = F / np.outer(sc, sc), G / sc
        moved = False
        while lam < 1e12:
            try:
                step = np.linalg.solve(Fs + lam * np.eye(idx.size), Gs)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            u_new = u.copy()
            u_new[idx] += step / sc
            u_new = _project(u_new, s, held)
            E_n, D_n, L_n, t_n = at(u_new)
            if L_n <= L:
                moved = True
                break
            lam *= 4.0
        if not moved:
            break
        gain = L - L_n
        u, E, D, L, t = u_new, E_n, D_n, L_n, t_n
        lam = max(lam / 3.0, 1e-10)
        if gain <= FIT_TOL:
            break
    return Profile(L, u, it)


def _held_value(name: str, psi: float) -> float:
    """The held coordinate's value for ``psi`` (sigma on the log scale, R, H)."""
    return math.exp(2.0 * psi) if name == "sigma" else psi


def profile_end(
    model: Any,
    theta: NDArray[np.float64],
    L_hat: float,
    free: NDArray[np.bool_],
    s: str,
    name: str,
    start: float,
    side: int,
    q: float,
    scale: float = 1.0,
) -> tuple[float, int, str | None]:
    """One end of the profile interval of ``name`` of ``s``: where ``sqrt(scale D) = q``.

    A secant on the signed root ``sign(psi - psi_hat) sqrt(scale D(psi))`` (``psi`` = ``log sigma``,
    ``R`` or ``H``) from the Wald end, at most :data:`MAX_EVALS` profile fits, each started from the
    better of the nearest point's optimum and the ridge extrapolated to ``psi``.

    Parameters
    ----------
    model, free, s
        As in :func:`profile_fit`.
    theta, L_hat
        The fit's optimum and its ``-2 log L``.
    name
        ``"sigma"``, ``"R"`` or ``"H"``.
    start
        The first point tried (the Wald end).
    side
        -1 for the lower end, +1 for the upper.
    q
        The quantile (1.96, or t's for few lines).
    scale
        The deviance's factor (``min(1, se_model^2 / se_robust^2)``).

    Returns
    -------
    tuple
        The end, the profile fits it took, and ``None`` or why the end is not a root (the profile
        stays below ``q`` up to the bound of the box, which is then the end).
    """
    held = IDX[{"sigma": f"a_{s}", "R": f"c_{s}", "H": f"H_{s}"}[name]]
    u_hat = to_coords(theta, s)
    psi_hat = 0.5 * math.log(u_hat[held]) if name == "sigma" else float(u_hat[held])
    lo_b, hi_b = (-math.inf, math.inf) if name == "sigma" else BOX[name]
    pts = [(psi_hat, 0.0)]  # (psi, signed root), the optimum first
    us = [u_hat]  # where each point's profile fit ended
    slope = _ridge_slope(model, u_hat, free, s, held)
    psi = math.log(start) if name == "sigma" else start
    n = 0
    for n in range(1, MAX_EVALS + 1):
        psi = min(max(psi, lo_b), hi_b)
        # the start: the nearest point's optimum, or the ridge extrapolated to psi (from the
        # information at the optimum the first time, then through the two nearest points)
        near = sorted(range(len(pts)), key=lambda i: abs(pts[i][0] - psi))
        u0 = us[near[0]].copy()
        if len(pts) == 1:
            u1 = u_hat + slope * (_held_value(name, psi) - u_hat[held])
        else:
            (pa, _), (pb, _) = pts[near[0]], pts[near[1]]
            ua, ub = us[near[0]], us[near[1]]
            u1 = ua + (ub - ua) * ((psi - pa) / (pb - pa)) if pb != pa else u0.copy()
        u0[held] = u1[held] = _held_value(name, psi)
        prof = profile_fit(model, _better_start(model, u0, u1, s, held), free, s, held)
        if not math.isfinite(prof.neg2loglik):
            return (psi if name != "sigma" else math.exp(psi)), n, "the spectrum is not positive there"
        us.append(prof.u)
        r = math.sqrt(max(scale * (prof.neg2loglik - L_hat), 0.0))
        pts.append((psi, r))
        if abs(r - q) <= ROOT_TOL:
            break
        if r < q and psi in (lo_b, hi_b):
            end = psi if name != "sigma" else math.exp(psi)
            return end, n, f"the profile stays within the deviance {q * q:.2f} up to the bound {end:g}"
        # secant through the two points closest to the root (the optimum the first time)
        (p1, r1), (p2, r2) = sorted(pts, key=lambda z: abs(z[1] - q))[:2]
        if r2 == r1:
            psi = psi + side * abs(psi - psi_hat)
        else:
            psi = p1 + (q - r1) * (p2 - p1) / (r2 - r1)
        if side * (psi - psi_hat) <= 0:  # the secant turned back past the optimum: go out further
            psi = psi_hat + 2.0 * (pts[-1][0] - psi_hat)
    return (math.exp(psi) if name == "sigma" else psi), n, None


def _ridge_slope(
    model: Any, u: NDArray[np.float64], free: NDArray[np.bool_], s: str, held: int
) -> NDArray[np.float64]:
    """``d u / d u_held`` along the ridge of the quadratic approximation at the optimum ``u``:
    ``-F_oo^+ F_oh`` over the other free coordinates (the predictor of Venzon & Moolgavkar 1988)."""
    act = np.flatnonzero(free & (np.arange(free.size) != held))
    t = from_coords(u, s)
    model._range_free = tuple(n for n in ("kappa", "b") if free[IDX[n]])
    E, D = model.evaluate(t)
    cols = np.append(act, held)
    J = _jacobian(u, s)[:, cols]
    F = model.information(E, D @ J)
    x_info = model.extra(t, E, D)[2]
    if x_info is not None:
        F = F + J.T @ x_info @ J
    slope = np.zeros(u.size)
    slope[act] = -np.linalg.pinv(F[:-1, :-1], rcond=1e-10) @ F[:-1, -1]
    slope[held] = 1.0
    return slope


def _better_start(
    model: Any, u0: NDArray[np.float64], u1: NDArray[np.float64], s: str, held: int
) -> NDArray[np.float64]:
    """Of two starts, the one with the smaller ``-2 log L`` (``u0`` where ``u1`` gives none)."""
    out = []
    for u in (u0, _project(u1, s, held)):
        t = from_coords(u, s)
        E, _ = model.evaluate(t, deriv=False)
        L = model.neg2loglik(E) + model.extra(t, E)[0] if np.all(E > 0) else math.inf
        out.append((L, u))
    return out[1][1] if out[1][0] < out[0][0] else out[0][1]


def profile_intervals(
    model: Any,
    theta: NDArray[np.float64],
    neg2loglik: float,
    free: NDArray[np.bool_],
    params: dict[str, dict[str, Any]],
    q: float = 1.96,
) -> int:
    """The profile intervals of every estimated ``sigma``, ``R``, ``H`` in place of the Wald ones.

    Parameters
    ----------
    model, free
        As in :func:`profile_fit`.
    theta, neg2loglik
        The fit's optimum and its ``-2 log L``.
    params
        The fit's ``params`` (:func:`~tlsnoise.noise.sources.results.derived_parameters`), changed
        in place: for every source with an estimated ``sigma``, ``ci95`` holds the profile intervals
        of the parameters it held Wald intervals of, ``ci95_wald`` those, ``ci95_method``
        :data:`METHOD`, and ``ci95_note`` why an end is a bound of the box (or the Wald end).
    q
        The intervals' quantile (:attr:`~tlsnoise.noise.sources.results.Covariance.quantile`).

    Returns
    -------
    int
        The profile fits it took.
    """
    fits = 0
    for s in SOURCES:
        p = params[s]
        if "ci95" not in p or p["origin"]["sigma"] != "estimate":
            continue
        wald = {k: list(v) for k, v in p["ci95"].items()}
        out: dict[str, list[float]] = {}
        notes: list[str] = []
        for name, (lo, hi) in wald.items():
            se_r, se_m = p["se"].get(name), p.get("se_model", {}).get(name)
            sys_se = SYSTEMATIC_SE.get(name, 0.0)
            if se_r is None or not math.isfinite(se_r):
                out[name] = [lo, hi]
                continue
            se_stat = math.sqrt(max(se_r * se_r - sys_se * sys_se, 0.0))
            scale = min(1.0, (se_m / se_stat) ** 2) if se_m and se_stat > 0 else 1.0
            est = float(p[name])
            ends = []
            for side, start in ((-1, lo), (1, hi)):
                box = BOX[name]
                if not box[0] < start < box[1]:  # a Wald end clipped to the box: from the estimate
                    start = est + side * q * se_stat
                try:
                    end, n, why = profile_end(model, theta, neg2loglik, free, s, name, start, side, q, scale)
                    if sys_se:
                        end = est + side * math.hypot(end - est, q * sys_se)
                except (np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
                    # no profile there: the Wald end (its SE holds the systematic part), said so
                    end, n, why = (lo, hi)[side > 0], 0, f"the profile failed ({e}): the Wald end"
                fits += n
                if why:
                    notes.append(f"{name}: {why}")
                ends.append(end)
            if name == "H":
                ends = [max(ends[0], H_LO), min(ends[1], 1.0)]
            elif name == "R":
                ends = [max(ends[0], 0.0), min(ends[1], 1.0)]
            out[name] = ends
        p["ci95_wald"] = wald
        p["ci95"] = out
        p["ci95_method"] = METHOD
        if notes:
            p["ci95_note"] = "; ".join(notes)
    return fits


def profile_judgement(model: Any, st: Any) -> int:
    """:func:`profile_intervals` at the fit's optimum: the hook of
    :func:`~tlsnoise.noise.sources.fit.fit_sources`.

    Parameters
    ----------
    model
        The likelihood the fit maximised.
    st
        Its :class:`~tlsnoise.noise.sources.judgement.Judgement` (``opt``, ``free``, ``cov``, ``params``;
        ``params`` changed in place).

    Returns
    -------
    int
        The profile fits it took.
    """
    o = st.opt
    return profile_intervals(model, o.theta, o.neg2loglik, st.free, st.params, st.cov.quantile)


__all__ = [
    "METHOD",
    "Profile",
    "from_coords",
    "profile_end",
    "profile_fit",
    "profile_intervals",
    "profile_judgement",
    "to_coords",
]
