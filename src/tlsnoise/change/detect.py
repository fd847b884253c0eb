"""Change between two epochs of any surface: M3C2 distances (py4dgeo) with a level of detection
from the fully populated stochastic model (:mod:`tlsnoise.change.lod`), beside py4dgeo's own and
the one of independent points, and the statistics of many tests."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..model.stochastic import StochasticModel
from .cylinders import cylinder_members
from .epoch import EpochPoints, grid_corepoints
from .lod import cylinder_weights, independent_mean_variance, mean_variance
from .m3c2 import m3c2_distances
from .multiple import FDR_METHODS, fdr_reject, two_sided_p

__all__ = ["ChangeOptions", "ChangeResult", "RangeModel", "detect_change", "given_model"]


@dataclass(frozen=True)
class RangeModel:
    """The range noise's dependence on the point (``model.json`` ``range_model``): its standard
    deviation times ``(cos incidence)^-kappa (I / I_median)^b``, the incidence on the core point's
    normal, ``I_median`` the median intensity of the epoch's points (the calibration's own reference
    is not in the model)."""

    kappa: float = 0.0
    b: float = 0.0

    @classmethod
    def from_dict(cls, doc: dict[str, Any] | None) -> RangeModel:
        doc = doc or {}
        return cls(float(doc.get("kappa") or 0.0), float(doc.get("b") or 0.0))


MAX_SLABS = 1000  # of max_distance / radius


def _real(v: object) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


@dataclass(frozen=True)
class ChangeOptions:
    """How the change is computed; lengths in metres.

    Attributes
    ----------
    radius
        Cylinder radius of M3C2.
    normal_radii
        Radii of py4dgeo's multi-scale normals (the one of least roughness is used).
    max_distance
        Half-length of the cylinder along the normal (the largest change it can find).
    spacing
        Edge of the grid cubes of the core points (when no core points are given).
    alpha
        Level of each test (and the false-discovery rate with ``fdr``).
    fdr
        ``"bh"`` (Benjamini-Hochberg: the false-discovery rate at ``alpha``, the default), ``"by"``
        (Benjamini-Yekutieli, valid under any dependence) or ``"none"`` (each core point at
        ``alpha``: on an unmoved surface ``alpha`` of them are flagged on average, and with
        correlated noise they come in clusters whose size varies from scan to scan).
    min_points
        Fewest points a cylinder of each epoch needs for its core point to be tested.
    m3c2ep
        Also run py4dgeo's M3C2EP with the models' standard deviations (``lod_m3c2ep``; slow).
    """

    radius: float = 0.025
    normal_radii: tuple[float, ...] = (0.05,)
    max_distance: float = 0.05
    spacing: float = 0.02
    alpha: float = 0.05
    fdr: str = "bh"
    min_points: int = 5
    m3c2ep: bool = False

    def validate(self) -> None:
        """Raise, naming the field, on an impossible option."""
        for name in ("radius", "max_distance", "spacing"):
            v = getattr(self, name)
            if not (_real(v) and math.isfinite(v) and v > 0):
                raise TlsnoiseError(f"must be a number > 0 [m], got {v!r}", field=name)
        radii = self.normal_radii
        if not (
            isinstance(radii, tuple | list)
            and radii
            and all(_real(v) and math.isfinite(v) and v > 0 for v in radii)
        ):
            raise TlsnoiseError(
                f"expected a tuple of radii > 0 [m], got {self.normal_radii!r}", field="normal_radii"
            )
        if not isinstance(self.m3c2ep, bool):
            raise TlsnoiseError(f"expected True or False, got {self.m3c2ep!r}", field="m3c2ep")
        if not (_real(self.alpha) and 0.0 < self.alpha < 1.0):
            raise TlsnoiseError(f"must lie in (0, 1), got {self.alpha!r}", field="alpha")
        if self.fdr not in FDR_METHODS:
            raise TlsnoiseError(f"expected one of {', '.join(FDR_METHODS)}, got {self.fdr!r}", field="fdr")
        if self.max_distance / self.radius > MAX_SLABS:  # py4dgeo's slabs of one cylinder: a hang
            raise TlsnoiseError(
                f"max_distance / radius must be at most {MAX_SLABS} (the cylinder is searched in slabs "
                f"of its radius), got {self.max_distance:g} / {self.radius:g} m",
                field="radius",
            )
        if not (isinstance(self.min_points, int | np.integer) and not isinstance(self.min_points, bool)):
            raise TlsnoiseError(f"must be an integer >= 1, got {self.min_points!r}", field="min_points")
        if self.min_points < 1:
            raise TlsnoiseError(f"must be an integer >= 1, got {self.min_points!r}", field="min_points")


@dataclass
class ChangeResult:
    """Per core point (arrays of ``k``; metres): ``core`` and ``normals`` ``(k, 3)``, py4dgeo's
    ``distance``, the model's ``sd`` of the distance, ``lod`` (``z sd``), ``p`` (two-sided),
    ``significant`` (the chosen rule), py4dgeo's ``lod_m3c2``, ``lod_independent`` (the same
    variances without correlation), ``n1``, ``n2`` (points per cylinder), ``tested`` (both
    cylinders hold ``min_points``), ``line``, ``row`` (the epoch-1 grid cell nearest each core
    point); ``summary`` the counts and the expected false alarms; ``lod_m3c2ep`` py4dgeo's M3C2EP
    LoD when asked for."""

    core: NDArray[np.float64]
    normals: NDArray[np.float64]
    distance: NDArray[np.float64]
    sd: NDArray[np.float64]
    lod: NDArray[np.float64]
    p: NDArray[np.float64]
    significant: NDArray[np.bool_]
    lod_m3c2: NDArray[np.float64]
    lod_independent: NDArray[np.float64]
    n1: NDArray[np.int64]
    n2: NDArray[np.int64]
    tested: NDArray[np.bool_]
    line: NDArray[np.int64]
    row: NDArray[np.int64]
    summary: dict[str, Any] = field(default_factory=dict)
    lod_m3c2ep: NDArray[np.float64] | None = None

    def __repr__(self) -> str:
        s = self.summary
        return (
            f"ChangeResult({s.get('n_tested')} core points tested, {s.get('n_significant')} significant "
            f"(alpha {s.get('alpha')}, fdr {s.get('fdr')!r}))"
        )

    def columns(self) -> dict[str, NDArray]:
        """The per-core-point table (``change.csv``'s columns, SI units)."""
        extra = {} if self.lod_m3c2ep is None else {"lod_m3c2ep_m": self.lod_m3c2ep}
        return {
            "x": self.core[:, 0],
            "y": self.core[:, 1],
            "z": self.core[:, 2],
            "nx": self.normals[:, 0],
            "ny": self.normals[:, 1],
            "nz": self.normals[:, 2],
            "distance_m": self.distance,
            "sd_m": self.sd,
            "lod_m": self.lod,
            "p": self.p,
            "significant": self.significant.astype(np.int64),
            "lod_m3c2_m": self.lod_m3c2,
            "lod_independent_m": self.lod_independent,
            "n1": self.n1,
            "n2": self.n2,
            "line": self.line,
            "row": self.row,
            **extra,
        }


def _epoch_variance(
    model: StochasticModel, rm: RangeModel, ep: EpochPoints, core, normals, opts: ChangeOptions, tree
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """``(Var(mean), Var(mean) of independent points, counts)`` of every core point's cylinder."""
    from ..memory import check_allocation

    cyl = cylinder_members(ep.xyz, core, normals, opts.radius, opts.max_distance, tree)
    check_allocation(
        cyl.index.size * 96,  # per cylinder entry: its weights, angles, lines and rows
        f"the {cyl.index.size} points of the cylinders of {core.shape[0]} core points",
        "choose fewer core points (--spacing) or a smaller --radius",
        field="corepoints",
    )
    inten = None
    if rm.b:
        i = ep.intensity
        if not (np.all(np.isfinite(i)) and np.all(i > 0)):
            raise TlsnoiseError(
                "the model's range noise depends on the intensity, but the scan has points without "
                "a positive intensity",
                path=ep.source,
                field="range_model.b",
            )
        inten = (i / np.median(i)) ** rm.b
    g = cylinder_weights(cyl, (ep.r, ep.phi, ep.lam), normals, ep.rotation, rm.kappa, inten)
    return (
        mean_variance(model, cyl, g, ep.line, ep.row),
        independent_mean_variance(model, cyl, g),
        cyl.counts,
    )


def detect_change(
    e1: EpochPoints,
    e2: EpochPoints,
    models: tuple[StochasticModel, StochasticModel],
    options: ChangeOptions | None = None,
    corepoints: NDArray[np.float64] | None = None,
    range_models: tuple[RangeModel, RangeModel] = (RangeModel(), RangeModel()),
) -> ChangeResult:
    """M3C2 of two epochs with the level of detection of the fully populated stochastic model.

    Parameters
    ----------
    e1, e2
        The epochs' points (:func:`~tlsnoise.change.epoch.epoch_points`), in one registered frame.
    models
        The stochastic model of each epoch (:class:`~tlsnoise.model.stochastic.StochasticModel`:
        the noise of range, phi and lam along and across scanning lines).
    options
        :class:`ChangeOptions`.
    corepoints
        ``(k, 3)`` core points [m]; default a grid (``options.spacing``) on the first epoch.
    range_models
        The range noise's dependence on incidence and intensity per epoch (:class:`RangeModel`).

    Returns
    -------
    ChangeResult
        Per core point the distance, its standard deviation and LoD under the model, p-value and
        verdict, py4dgeo's LoD and that of independent points.

    Examples
    --------
    Two simulated scans of an unmoved 0.2 m panel at 4 m, the second moved by 1 mm towards the
    scanner; the noise given (0.3 mm, 2", flicker R 0.6, H 0.95 starting afresh at every line):

    >>> from dataclasses import replace
    >>> from tlsnoise.change import epoch_points
    >>> from tlsnoise.simulation import PanelScenario, simulate_panel
    >>> sc = PanelScenario(width=0.2, height=0.2, distance=4.0, seed=1)
    >>> e1 = epoch_points(simulate_panel(sc).scan)
    >>> e2 = epoch_points(simulate_panel(replace(sc, seed=2, shift=-1e-3)).scan)
    >>> m = given_model(3e-4, 9.7e-6, 9.7e-6, R=0.6, H=0.95, time_model="lines_independent")
    >>> res = detect_change(e1, e2, (m, m), ChangeOptions(spacing=0.05))
    >>> res.summary["n_tested"], res.summary["n_significant"]
    (16, 16)
    >>> bool(abs(float(np.median(res.distance)) - 1e-3) < 3 * float(np.median(res.sd)))
    True
    """
    from scipy.spatial import cKDTree
    from scipy.special import ndtri

    from ..memory import check_allocation

    _check_arguments(e1, e2, models, options, range_models)
    opts = options or ChangeOptions()
    opts.validate()
    check_allocation(
        (e1.m + e2.m) * 200,  # per point: the Jacobians, the search trees, the cylinders' entries
        f"change detection of two epochs of {e1.m} and {e2.m} points",
        "crop the epochs to the surface of interest, or choose fewer core points (--spacing)",
        field="epochs",
    )
    try:
        core = grid_corepoints(e1.xyz, opts.spacing) if corepoints is None else np.asarray(corepoints, float)
    except TlsnoiseError:
        raise
    except (TypeError, ValueError):
        raise TlsnoiseError(
            f"expected core points as (k, 3) coordinates [m], got {type(corepoints).__name__}",
            field="corepoints",
        ) from None
    if core.ndim != 2 or core.shape[1] != 3 or core.shape[0] == 0 or not np.isfinite(core).all():
        raise TlsnoiseError(
            f"expected core points as (k, 3) finite coordinates, got {core.shape}", field="corepoints"
        )
    tree1 = cKDTree(e1.xyz)
    m = m3c2_distances(
        e1.xyz, e2.xyz, core, opts.radius, opts.normal_radii, opts.max_distance, e1.origin, tree1
    )
    from concurrent.futures import ThreadPoolExecutor

    # no radius of normal_radii holding 3 points off one line: py4dgeo has no normal (nor distance)
    normal_ok = m.has_normal
    if not normal_ok.any():
        raise TlsnoiseError(
            "no core point has a normal (nothing was tested): too few points of the first epoch within "
            f"the normal radii {', '.join(f'{r:g}' for r in opts.normal_radii)} m of each; expected core "
            "points on the surface and radii of several point spacings",
            field="normal_radii" if corepoints is None else "corepoints",
        )
    # not tested (below); the cylinders need a direction
    normals = np.where(normal_ok[:, None], m.normals, np.array([0.0, 0.0, 1.0]))

    def one(k: int) -> tuple[Any, ...]:
        ep = (e1, e2)[k]
        tree = tree1 if k == 0 else cKDTree(ep.xyz)
        return (tree, *_epoch_variance(models[k], range_models[k], ep, core, normals, opts, tree))

    # the two epochs side by side: NumPy, SciPy's trees and FFTs release the GIL in their loops
    with ThreadPoolExecutor(2) as pool:
        (t1, v1, i1, n1), (_, v2, i2, n2) = pool.map(one, (0, 1))
    tested = (n1 >= opts.min_points) & (n2 >= opts.min_points) & np.isfinite(m.distance) & normal_ok
    if not tested.any():  # no verdict of "no change" from no test
        raise TlsnoiseError(
            f"none of the {core.shape[0]} core points has {opts.min_points} points of each epoch "
            f"within its cylinder (radius {opts.radius:g} m, half-length {opts.max_distance:g} m): "
            "nothing was tested; expected two epochs of one surface in one registered frame, and core "
            "points on it (or a wider radius / max_distance)",
            path=f"{e1.source or 'epoch 1'}, {e2.source or 'epoch 2'}",
            field="corepoints",
        )
    z = float(ndtri(1.0 - opts.alpha / 2.0))
    sd = np.where(tested, np.sqrt(v1 + v2), np.nan)
    p = np.where(tested, two_sided_p(m.distance, sd), np.nan)
    _, near = t1.query(core)
    res = ChangeResult(
        core=core,
        normals=m.normals,
        distance=np.where(tested, m.distance, np.nan),
        sd=sd,
        lod=z * sd,
        p=p,
        significant=fdr_reject(p, opts.alpha, opts.fdr),
        lod_m3c2=np.where(tested, m.lod, np.nan),
        lod_independent=np.where(tested, z * np.sqrt(i1 + i2), np.nan),
        n1=n1,
        n2=n2,
        tested=tested,
        line=e1.line[near],
        row=e1.row[near],
    )
    if opts.m3c2ep:
        from .m3c2 import m3c2ep_lod

        sig = tuple(tuple(mm.channels[c].sigma for c in ("r", "phi", "lam")) for mm in models)
        ep = np.full(core.shape[0], np.nan)
        ep[tested] = m3c2ep_lod(
            e1.xyz, e2.xyz, core[tested], m.normals[tested], opts.radius, opts.max_distance, sig,
            (e1.origin, e2.origin),
        )  # fmt: skip
        res.lod_m3c2ep = ep
    res.summary = _summary(res, opts, z, int(np.sum((n1 != m.n1) | (n2 != m.n2))), corepoints is None)
    res.summary["notes"] = _notes(res, opts, m.has_normal)
    res.summary["time_models"] = [mm.time.kind for mm in models]
    return res


def _check_arguments(e1: Any, e2: Any, models: Any, options: Any, range_models: Any) -> None:
    """The front door of :func:`detect_change`: each argument of its type, the field named."""
    for name, e in (("e1", e1), ("e2", e2)):
        if not isinstance(e, EpochPoints):
            raise TlsnoiseError(
                f"expected EpochPoints (tlsnoise.change.epoch_points(scan)), got {type(e).__name__}",
                field=name,
            )
    for name, pair, kind in (("models", models, StochasticModel), ("range_models", range_models, RangeModel)):
        if not (isinstance(pair, tuple | list) and len(pair) == 2 and all(isinstance(x, kind) for x in pair)):
            raise TlsnoiseError(
                f"expected a pair of {kind.__name__} (one per epoch), got {pair!r:.80}", field=name
            )
    if options is not None and not isinstance(options, ChangeOptions):
        raise TlsnoiseError(f"expected ChangeOptions or None, got {type(options).__name__}", field="options")


def _summary(res: ChangeResult, opts: ChangeOptions, z: float, mismatch: int, grid: bool) -> dict[str, Any]:
    """The counts, the medians of the LoDs, the significant distances and the options."""
    k = int(res.tested.sum())
    sig = res.significant
    d = np.abs(res.distance)
    return {
        "n_core": int(res.core.shape[0]),
        "n_tested": k,
        "n_significant": int(sig.sum()),
        "n_exceeding_lod": int(np.sum(d > res.lod)),
        "n_exceeding_lod_m3c2": int(np.sum(d > res.lod_m3c2)),
        "n_exceeding_lod_independent": int(np.sum(d > res.lod_independent)),
        "n_exceeding_lod_m3c2ep": None if res.lod_m3c2ep is None else int(np.sum(d > res.lod_m3c2ep)),
        "expected_false_alarms": opts.alpha * k,  # beyond the LoD of each core point, if nothing moved
        "alpha": opts.alpha,
        "fdr": opts.fdr,
        "z": z,
        "median_lod_m": _median(res.lod),
        "median_lod_m3c2_m": _median(res.lod_m3c2),
        "median_lod_independent_m": _median(res.lod_independent),
        "median_lod_m3c2ep_m": None if res.lod_m3c2ep is None else _median(res.lod_m3c2ep),
        "max_abs_distance_significant_m": float(np.max(d[sig])) if sig.any() else None,
        "significant_distance_m": {
            "median": float(np.median(res.distance[sig])),
            "min": float(np.min(res.distance[sig])),
            "max": float(np.max(res.distance[sig])),
        }
        if sig.any()
        else None,
        "cylinder_count_mismatch": mismatch,
        "options": {
            "radius_m": opts.radius,
            "normal_radii_m": list(opts.normal_radii),
            "max_distance_m": opts.max_distance,
            "spacing_m": opts.spacing if grid else None,
            "min_points": opts.min_points,
        },
    }


def _notes(res: ChangeResult, opts: ChangeOptions, has_normal: NDArray[np.bool_]) -> list[str]:
    """What the user should know of the run: core points without a normal or untested, the
    cylinder's length where py4dgeo changes it, core points given twice."""
    notes = []
    k, n = int(res.tested.sum()), res.core.shape[0]
    if not has_normal.all():
        notes.append(
            f"{int((~has_normal).sum())} core point(s) have fewer than 3 points of the first epoch off "
            "one line within every normal radius (no normal): not tested"
        )
    if k < 0.5 * n:
        notes.append(
            f"only {k} of {n} core points could be tested: are the core points on the surface, and does "
            "--radius reach the neighbouring points?"
        )
    if opts.max_distance < opts.radius:
        notes.append(
            f"the cylinders' half-length is the radius, {opts.radius:g} m, not --max-distance "
            f"{opts.max_distance:g} m (py4dgeo never makes it shorter)"
        )
    dup = n - np.unique(res.core, axis=0).shape[0]
    if dup:
        notes.append(f"{dup} core point(s) given more than once: each is tested (and counted) again")
    return notes


def _median(a: NDArray[np.float64]) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else None


def given_model(
    sigma_range: float,
    sigma_phi: float,
    sigma_lam: float,
    R: float = 0.0,
    H: float = 0.95,
    time_model: str = "continuous",
    samples_per_line: float | None = None,
) -> StochasticModel:
    """A stochastic model from given standard deviations [m, rad] (a specification sheet or a
    calibration): every channel ``sigma^2 [(1 - R) delta + R gamma_H]`` (the corrected Eq. 7),
    flicker continuous in time over the scan (``samples_per_line`` apart) or lines independent."""
    from ..model.schema import SIGMA_RANGE
    from ..model.stochastic import ChannelModel, TimeModel

    def real(v: object) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    for name, c, v in (
        ("sigma_range", "r", sigma_range),
        ("sigma_phi", "phi", sigma_phi),
        ("sigma_lam", "lam", sigma_lam),
    ):
        lo, hi, unit = SIGMA_RANGE[c]  # the bounds of a model file's sigma
        if not (real(v) and lo <= v <= hi):
            raise TlsnoiseError(f"must be a number in [{lo:g}, {hi:g}] {unit}, got {v!r}", field=name)
    if not (real(R) and 0.0 <= R <= 1.0):
        raise TlsnoiseError(f"the flicker share must lie in [0, 1], got {R!r}", field="fn_share")
    if not (real(H) and 0.0 < H < 1.0):
        raise TlsnoiseError(f"the Hurst exponent must lie in (0, 1), got {H!r}", field="hurst")
    if samples_per_line is not None and not real(samples_per_line):
        raise TlsnoiseError(f"expected a number, got {samples_per_line!r}", field="samples_per_line")
    if time_model not in ("continuous", "lines_independent"):
        raise TlsnoiseError(
            f"expected 'continuous' or 'lines_independent', got {time_model!r}", field="time_model"
        )
    if time_model == "continuous" and R > 0 and samples_per_line is None:
        raise TlsnoiseError(
            "flicker continuous in time needs the samples of one line period: give --preset or "
            "--f-laser (or --time-model lines_independent)",
            field="time_model",
        )
    spl = samples_per_line if time_model == "continuous" else None
    kind = time_model if (time_model != "continuous" or spl is not None) else "lines_independent"
    chans = {
        "r": ChannelModel(sigma_range, R, H),
        "phi": ChannelModel(sigma_phi, R, H),
        "lam": ChannelModel(sigma_lam, R, H),
    }
    return StochasticModel(chans, meta={"source": "given"}, time=TimeModel(kind, spl))
