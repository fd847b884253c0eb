"""Black and white targets: the range offset between dark and bright fields, fitted with the plane.

Targets made of dark and bright fields (checkerboards, black/white signalised targets, paper
patterns) are measured with a range that depends on the reflectance: the dark fields lie a
fraction of a millimetre off the bright ones, and they are noisier.  Left in the misclosures, the
pattern of fields is a low-frequency signal along and across the lines, which the noise model can
only read as flicker.  Here:

1. **Two classes** where the target has them: the Otsu threshold of the log intensity, kept only
   where the two classes are well apart (their medians more than 4 within-class robust SDs apart)
   and each holds at least 5 % of the points; otherwise the target is one class and nothing is
   changed.
2. **Field boundaries and mixed pixels** (a point with a grid neighbour of the other class, where the
   footprint straddles both) are left out of the offset and counted.
3. **The offset** ``delta`` (dark minus bright, along the range, metres) by weighted least squares
   of the misclosures ``w = n^T P - d`` on ``[1, col, row, D B_r]`` (the plane's offset and tilt
   refitted with it; ``D`` = 1 on dark points, ``B_r = dw/dr = n^T u``), each class weighted by the
   inverse variance of its residuals, with a standard error robust to the noise's correlation
   along each line (clusters = lines, CR1).
4. The offset is then taken out of every dark point's misclosure (boundary points included, at
   their class) before the source model sees them: only the noise is left.

:func:`intensity_offset` returns the record that ``result.json`` carries as
``systematics.intensity_offset``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["correct_misclosures", "intensity_classes", "intensity_offset"]

MIN_SHARE = 0.05  # the smaller class holds at least this share of the points
MIN_SEPARATION = 4.0  # class medians apart by this many within-class robust SDs (of log intensity)


def _otsu(x: NDArray[np.float64], bins: int = 256) -> float:
    """Otsu's threshold of ``x`` (the split that maximises the between-class variance)."""
    h, edges = np.histogram(x, bins=bins)
    p = h / max(h.sum(), 1)
    mids = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(p)
    m = np.cumsum(p * mids)
    mt = m[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m) ** 2 / (w0 * (1 - w0))
    between[~np.isfinite(between)] = -1.0
    return float(edges[int(np.argmax(between)) + 1])


def _robust_sd(x: NDArray[np.float64]) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def intensity_classes(
    intensity: NDArray[np.float64] | None,
    cols: NDArray[np.integer],
    rows: NDArray[np.integer],
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], float] | None:
    """Dark points, boundary points and the threshold (on the intensity) of a two-class target, or
    ``None`` for a target of one class (see the module docstring, steps 1 and 2)."""
    if intensity is None:
        return None
    i = np.asarray(intensity, float)
    ok = np.isfinite(i) & (i > 0)
    if ok.sum() < 100:
        return None
    x = np.log(np.where(ok, i, np.nan))
    t = _otsu(x[ok])
    dark = ok & (x < t)
    bright = ok & (x >= t)
    nd, nb = int(dark.sum()), int(bright.sum())
    if min(nd, nb) < MIN_SHARE * (nd + nb):
        return None
    sd = np.sqrt(0.5 * (_robust_sd(x[dark]) ** 2 + _robust_sd(x[bright]) ** 2))
    if not np.median(x[bright]) - np.median(x[dark]) > MIN_SEPARATION * max(sd, 1e-12):
        return None
    # a point whose 4-neighbour on the grid is of the other class straddles a field boundary
    c = np.asarray(cols, np.int64)
    r = np.asarray(rows, np.int64)
    c = c - c.min()
    r = r - r.min()
    grid = np.full((int(c.max()) + 3, int(r.max()) + 3), -1, np.int8)
    grid[c + 1, r + 1] = np.where(ok, dark, -1).astype(np.int8)
    me = grid[c + 1, r + 1]
    boundary = np.zeros(c.size, bool)
    for dc, dr in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        other = grid[c + 1 + dc, r + 1 + dr]
        boundary |= (other >= 0) & (other != me)
    return dark, boundary | ~ok, float(np.exp(t))


def _cluster_se(X: NDArray, e: NDArray, w: NDArray, groups: NDArray) -> NDArray[np.float64]:
    """CR1 cluster-robust covariance of weighted least squares ``(X^T W X)^-1 X^T W e``."""
    Xw = X * w[:, None]
    bread = np.linalg.inv(X.T @ Xw)
    u = Xw * e[:, None]
    _, g = np.unique(groups, return_inverse=True)
    G = int(g.max()) + 1
    S = np.zeros((G, X.shape[1]))
    np.add.at(S, g, u)
    n, k = X.shape
    c = G / max(G - 1, 1) * (n - 1) / max(n - k, 1)
    return c * bread @ (S.T @ S) @ bread


def intensity_offset(mc: Any) -> dict[str, Any] | None:
    """The dark-minus-bright range offset of a target's misclosures ``mc``
    (:class:`~tlsnoise.extraction.target.Misclosures`), or ``None`` for a target of one class.

    Returns
    -------
    dict
        ``value`` and ``se`` [m] (dark minus bright, along the range: positive, the dark fields
        measured farther), ``z``, ``n_dark``, ``n_bright``, ``n_boundary`` (left out), the intensity
        ``threshold``, each class's range noise ``sd_dark_m``, ``sd_bright_m`` (the residuals' SD over
        ``|B_r|``), their ratio, the number of line clusters and the ``method``.
    """
    cls = intensity_classes(mc.intensity, mc.cols, mc.rows)
    if cls is None:
        return None
    dark, boundary, thr = cls
    from .target import fields_of_one_target

    if not fields_of_one_target(mc.w, dark):
        return None  # one of the classes is not a field of the target (outliers): no offset
    use = ~boundary
    if use.sum() < 50 or dark[use].sum() < 20 or (~dark[use]).sum() < 20:
        return None
    br = mc.B[:, 0]
    X = np.column_stack([np.ones(mc.w.size), mc.cols, mc.rows, dark * br])[use]
    X[:, 1:3] -= X[:, 1:3].mean(axis=0)
    y = mc.w[use]
    d = dark[use]
    wts = np.ones(y.size)
    for _ in range(2):  # each class weighted by the inverse variance of its residuals
        beta = np.linalg.lstsq(X * np.sqrt(wts)[:, None], y * np.sqrt(wts), rcond=None)[0]
        e = y - X @ beta
        v_d, v_b = float(np.mean(e[d] ** 2)), float(np.mean(e[~d] ** 2))
        wts = np.where(d, 1.0 / max(v_d, 1e-30), 1.0 / max(v_b, 1e-30))
    beta = np.linalg.lstsq(X * np.sqrt(wts)[:, None], y * np.sqrt(wts), rcond=None)[0]
    e = y - X @ beta
    cov = _cluster_se(X, e, wts, mc.cols[use])
    se = float(np.sqrt(cov[3, 3]))
    scale = np.abs(br[use])
    sd_d = float(np.sqrt(np.mean((e[d] / scale[d]) ** 2)))
    sd_b = float(np.sqrt(np.mean((e[~d] / scale[~d]) ** 2)))
    return {
        "value": float(beta[3]),
        "se": se,
        "z": float(beta[3] / se) if se > 0 else None,
        "n_dark": int(d.sum()),
        "n_bright": int((~d).sum()),
        "n_boundary": int(boundary.sum()),
        "threshold": thr,
        "sd_dark_m": sd_d,
        "sd_bright_m": sd_b,
        "noise_ratio": sd_d / sd_b if sd_b > 0 else None,
        "n_lines": int(np.unique(mc.cols[use]).size),
        "unit": "m",
        "method": "two intensity classes (Otsu on log intensity); weighted least squares of the "
        "misclosures on the plane's offset and tilt and the dark points' range offset; "
        "cluster-robust SE by line (CR1); field boundaries and mixed pixels left out",
    }


def correct_misclosures(mc: Any, offset: dict[str, Any] | None) -> Any:
    """``mc`` with the dark points' range offset taken out of their misclosures (module docstring,
    step 4); ``mc`` itself where there is no offset."""
    if offset is None:
        return mc
    cls = intensity_classes(mc.intensity, mc.cols, mc.rows)
    if cls is None:  # pragma: no cover - the offset came from these classes
        return mc
    dark = cls[0]
    w = mc.w - offset["value"] * dark * mc.B[:, 0]
    return replace(mc, w=w - np.mean(w - mc.w))
