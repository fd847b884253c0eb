"""Which planar patches to use as targets: by what each adds to the information of the source
parameters (the Cramer-Rao machinery of ``tlsnoise plan``).

For every patch the condition rows ``B`` of its points (Eq. 5 of the Gauss-Helmert plane, at the
observed polar coordinates and the patch's plane) give the Fisher information ``F_p`` of the source
model's likelihood (:func:`tlsnoise.noise.sources.source_information`'s model) at an assumed noise
(the prior's sigmas; flicker share and H as ``plan`` assumes them).  Lines of different patches are
independent in that likelihood, so the information of a set is the sum of its patches'.  The patches
are chosen greedily: each step adds the patch that most lowers

``J(S) = sum_s log(SE(sigma_s) / sigma_s)``,

the three sources' relative Cramer-Rao standard errors (with the plausible-range precision of the
fit, so that a source no patch identifies has a finite, large SE), until ``max_patches`` are chosen
or no patch lowers ``J`` by :data:`MIN_GAIN` (1 %).  A patch's information is computed on at most
:data:`INFO_POINTS` of its samples (every g-th line) and scaled by the share kept: information adds
over lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from ...extraction.patches import Patch
from ...geometry.ghm import condition_rows
from ...geometry.polar import cartesian_to_polar
from ...scan import Scan
from .data import source_data
from .params import MIN_SEGMENT, SOURCES, Theta

__all__ = ["ASSUMED_SHAPE", "PatchChoice", "choose_patches", "patch_data", "patch_information"]

ASSUMED_SHAPE = (0.5, 0.9)  # (R, H) of every source assumed for the information (as plan's defaults)
INFO_POINTS = 30_000  # samples of a patch its information is computed on (whole lines)
MIN_GAIN = 0.01  # a patch must lower J by this much (about 1 % of the sigmas' SEs) to be added


@dataclass(frozen=True)
class PatchChoice:
    """The patches chosen (indices into the list given, in the order chosen) and, per patch, what it
    adds and what it identifies alone."""

    chosen: list[int]
    gain: list[float | None]  # drop of J when the patch was added (None: not chosen)
    alone: list[dict[str, bool]]  # per patch: the sigmas its own information identifies
    se: dict[str, float]  # the relative CRB SE of each sigma with the chosen set
    assumed: dict[str, float]
    reasons: dict[int, str] = field(default_factory=dict)  # why a patch was not chosen


def patch_data(scan: Scan, patch: Patch, max_points: int = INFO_POINTS) -> tuple[Any, float]:
    """The source model's segments of a patch's points (misclosures 0: only the Jacobians count), on
    every g-th line so that at most ``max_points`` samples remain, and the share kept."""
    cols, rows = patch.cols, patch.rows
    lines = np.unique(cols)
    g = max(1, math.ceil(cols.size / max_points))
    keep = np.isin(cols, lines[::g])
    cols, rows = cols[keep], rows[keep]
    r, phi, lam = cartesian_to_polar(scan.xyz[cols, rows])
    _, B = condition_rows("polar", np.stack([r, phi, lam], axis=1), patch.normal)
    data = source_data(cols, rows, np.zeros(cols.size), B, None, MIN_SEGMENT)
    return data, float(keep.sum()) / float(patch.n_points)


def _theta(assumed: dict[str, float]) -> NDArray[np.float64]:
    R, H = ASSUMED_SHAPE
    return Theta.from_sources({s: (assumed[s], R, H) for s in SOURCES}).values


def patch_information(data: Any, assumed: dict[str, float], share: float = 1.0) -> NDArray[np.float64]:
    """``(12, 12)``: the Fisher information of the source model (constant range model, lines
    independent) at the assumed sigmas ``{"r": m, "phi": rad, "lam": rad}``, divided by ``share``
    (the share of the patch's samples ``data`` holds)."""
    from .spectral import SpectralModel

    model = SpectralModel.build(data, with_means=True, periodogram=False)
    E, D = model.evaluate(_theta(assumed))
    return model.information(E, D) / max(share, 1e-12)


def _relative_se(F: NDArray[np.float64], assumed: dict[str, float], widths: NDArray[np.float64]):
    """The relative SE of each source's sigma from the information ``F`` of the constant model (the
    variances and H of the three sources free) with the plausible-range precision added."""
    th = _theta(assumed)
    free = Theta(th).free_mask("constant", False)
    act = np.flatnonzero(free)
    Fa = F[np.ix_(act, act)] + np.diag(12.0 / widths[act] ** 2)
    try:
        C = np.linalg.inv(Fa)
    except np.linalg.LinAlgError:
        C = np.linalg.pinv(Fa)
    tv = Theta(th)
    out = {}
    for s in SOURCES:
        g = tv.gradients(s)["sigma"][act]
        out[s] = math.sqrt(max(float(g @ C @ g), 0.0)) / assumed[s]
    return out


def choose_patches(
    scan_patches: list[tuple[Scan, Patch]], assumed: dict[str, float], max_patches: int
) -> PatchChoice:
    """The patches to use (module docstring): ``scan_patches`` the candidates with their scans,
    ``assumed`` the sigmas the information is computed at (e.g. the prior)."""
    from .exact import source_information
    from .spectral import plausible_widths

    if max_patches < 1:
        raise TlsnoiseError(f"must be at least 1, got {max_patches}", field="max_patches")
    infos: list[NDArray[np.float64] | None] = []
    alone: list[dict[str, bool]] = []
    reasons: dict[int, str] = {}
    widths = None
    R, H = ASSUMED_SHAPE
    values = {s: {"sigma": assumed[s], "R": R, "H": H} for s in SOURCES}
    for i, (scan, p) in enumerate(scan_patches):
        try:
            data, share = patch_data(scan, p)
        except TlsnoiseError:
            infos.append(None)
            alone.append(dict.fromkeys(SOURCES, False))
            reasons[i] = f"no line of {MIN_SEGMENT} points or more"
            continue
        if widths is None:
            widths = plausible_widths(data, assumed["r"] ** 2)
        infos.append(patch_information(data, assumed, share))
        crb = source_information(data, values)["sources"]
        alone.append({s: bool(crb[s]["identified"]["sigma"]) for s in SOURCES})
    chosen: list[int] = []
    gain: list[float | None] = [None] * len(scan_patches)
    if widths is None:
        raise TlsnoiseError("no patch holds a line long enough for the source model", field="scene")
    F = np.zeros((12, 12))

    def J(Fm):
        return sum(math.log(v) for v in _relative_se(Fm, assumed, widths).values())

    current = J(F)
    while len(chosen) < max_patches:
        best, best_j = None, current
        for i, Fi in enumerate(infos):
            if Fi is None or i in chosen:
                continue
            j = J(F + Fi)
            if j < best_j - 1e-12:
                best, best_j = i, j
        if best is None or (chosen and current - best_j < MIN_GAIN):
            break
        gain[best] = current - best_j
        chosen.append(best)
        F = F + infos[best]
        current = best_j
    for i in range(len(scan_patches)):
        if i not in chosen and i not in reasons:
            reasons[i] = (
                f"beyond --max-patches {max_patches}"
                if len(chosen) >= max_patches
                else f"adds less than {100 * MIN_GAIN:g} % to the information of the source sigmas"
            )
    return PatchChoice(chosen, gain, alone, _relative_se(F, assumed, widths), dict(assumed), reasons)
