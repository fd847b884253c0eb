"""Digital twin of the panel experiment (docs/guide.md, simulate).

A rectangular planar panel of ``width x height`` [m] whose centre lies at ``distance`` [m] on the
scanner's x axis (horizontal line of sight, ``lam = 0``, ``phi = pi/2``), tilted by ``yaw`` about the
vertical axis and ``pitch`` about the horizontal axis.  The scanner samples a regular grid of
``lam`` (one column = one vertical scanning line) and ``phi`` (one row = one time step) with the
angular step ``2 pi * 14 / f_laser``.  Noise is generated in time order over whole lines per channel:
``s_c (sqrt(R_c) FN_c + sqrt(1 - R_c) WN_c)``, FN exact fGn (Davies-Harte) or power law, with an
optional correlation between the FN parts of phi and lam.  An optional overexposed disc in the middle
of the panel produces range outliers, as in the paper's experiment.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._version import __version__
from ..errors import TlsnoiseError
from ..geometry.polar import polar_to_cartesian
from ..io.atomic import write_json
from ..io.ptx import write_ptx
from ..memory import check_allocation
from ..noise.generators import fgn, mixed_noise, powerlaw_noise
from ..presets import angular_step, get_preset
from ..scan import Scan, ScanMeta
from .freeform import FreeForm, intersect

__all__ = ["ChannelNoise", "PanelScenario", "SimulatedScan", "simulate_panel", "write_simulation"]

from ..observations import CHANNELS


@dataclass
class ChannelNoise:
    """Noise of one observation channel: ``sigma (sqrt(R) FN + sqrt(1 - R) WN)``.

    ``sigma`` in metres (range) or radians (angles); FN is fGn with Hurst ``H`` unless ``d`` is given
    (power law ``(1 - B)^(-d)``).
    """

    sigma: float
    R: float = 0.0
    H: float = 0.95
    d: float | None = None

    def validate(self, name: str) -> None:
        """Raise on a negative sigma, a share outside [0, 1] or an exponent outside its range."""
        if not (self.sigma >= 0 and math.isfinite(self.sigma)):
            raise TlsnoiseError(
                f"sigma must be a finite number >= 0, got {self.sigma}", field=f"{name}.sigma"
            )
        if not 0.0 <= self.R <= 1.0:
            raise TlsnoiseError(f"R must lie in [0, 1], got {self.R}", field=f"{name}.R")
        if self.d is None and not 0.0 < self.H < 1.0:
            raise TlsnoiseError(f"H must lie in (0, 1), got {self.H}", field=f"{name}.H")
        if self.d is not None and not self.d > -0.5:
            raise TlsnoiseError(f"d must be > -0.5, got {self.d}", field=f"{name}.d")


TIME_MODELS = ("lines_independent", "continuous")
CONTINUOUS_BYTES_PER_SAMPLE = 100  # the Davies-Harte embedding of the whole time axis (complex, 2n)


DARK_SHARE = 0.15  # the dark fields' intensity over the bright ones' (a checkerboard target)


def _default_noise() -> dict[str, ChannelNoise]:
    arcsec = math.pi / 180 / 3600
    return {
        "r": ChannelNoise(0.3e-3, 0.5, 0.95),
        "phi": ChannelNoise(2.0 * arcsec, 0.6, 0.95),
        "lam": ChannelNoise(2.0 * arcsec, 0.55, 0.95),
    }


@dataclass
class PanelScenario:
    """Everything that defines a simulated scan.  Angles in radians, lengths in metres."""

    preset: str | None = "SH"
    f_laser_hz: float | None = None
    mirror_rev_per_s: float = 14.0
    width: float = 0.5
    height: float = 0.5
    distance: float = 5.0
    yaw: float = 0.0
    pitch: float = 0.0
    shift: float = 0.0  # the panel moved along its normal [m] (a second epoch of a deformation test)
    noise: dict[str, ChannelNoise] = field(default_factory=_default_noise)
    rho_phi_lam: float = 0.0
    range_incidence_kappa: float = 0.0
    range_intensity_b: float = 0.0
    intensity_lambertian: bool = False
    outlier_radius: float = 0.0
    outlier_offset: tuple[float, float] = (0.005, 0.03)
    margin_cells: int = 2
    seed: int = 0
    # "lines_independent": each line's flicker starts afresh (the per-line model); "continuous": the
    # flicker of each channel is one process in time over the scan, the lines one mirror revolution
    # (f_laser / mirror_rev_per_s samples) apart
    time_model: str = "lines_independent"
    # a repeatable surface on the panel (unevenness): a Gaussian process along the normal in the
    # panel's coordinates, covariance surface_sigma^2 exp(-d^2 / (2 surface_length^2)); drawn from
    # surface_seed, not seed, so that repeated scans (other seeds) see the same surface
    surface_sigma: float = 0.0
    surface_length: float = 0.05
    surface_seed: int = 0
    # a free-form target (a cylinder section) and its deformations (a bump, a step): tlsnoise change
    freeform: FreeForm | None = None
    # a black/white checkerboard of square fields of this size [m] (0: a uniform grey target): the
    # dark fields reflect DARK_SHARE of the bright ones' intensity, lie dark_range_offset [m]
    # farther along the range and have dark_noise_factor times the range noise
    checker: float = 0.0
    dark_range_offset: float = 0.0
    dark_noise_factor: float = 1.0

    def resolved_f_laser(self) -> float:
        """The laser measuring frequency [Hz]: given, or the preset's."""
        if self.f_laser_hz is not None:
            return float(self.f_laser_hz)
        if self.preset is None:
            raise TlsnoiseError("give a preset or f_laser_hz", field="preset")
        return get_preset(self.preset).f_laser_hz

    def validate(self) -> None:
        """Raise, naming the field, on an impossible scenario."""
        for k in ("width", "height", "distance"):
            v = getattr(self, k)
            if not (v > 0 and math.isfinite(v)):
                raise TlsnoiseError(f"must be a positive length in metres, got {v}", field=k)
        for k in ("yaw", "pitch"):
            v = getattr(self, k)
            if not abs(v) < math.radians(80):
                raise TlsnoiseError(f"tilt must be within +-80 degrees, got {math.degrees(v):.1f}", field=k)
        if not (math.isfinite(self.shift) and abs(self.shift) < 0.5 * self.distance):
            raise TlsnoiseError(
                f"must be a finite shift smaller than half the distance, got {self.shift}", field="shift"
            )
        if not -1.0 <= self.rho_phi_lam <= 1.0:
            raise TlsnoiseError(f"must lie in [-1, 1], got {self.rho_phi_lam}", field="rho_phi_lam")
        if set(self.noise) != set(CHANNELS):
            raise TlsnoiseError(f"noise must name the channels {CHANNELS}", field="noise")
        for c, nz in self.noise.items():
            nz.validate(c)
        ph, la = self.noise["phi"], self.noise["lam"]
        if self.rho_phi_lam != 0.0 and (ph.H, ph.d) != (la.H, la.d):
            raise TlsnoiseError(
                "correlated phi/lam flicker parts need the same FN model (H or d) in both channels",
                field="rho_phi_lam",
            )
        if not -2.0 <= self.range_incidence_kappa <= 4.0:
            raise TlsnoiseError("must lie in [-2, 4]", field="range_incidence_kappa")
        if not -3.0 <= self.range_intensity_b <= 3.0:
            raise TlsnoiseError("must lie in [-3, 3]", field="range_intensity_b")
        if self.range_intensity_b != 0.0 and not self.intensity_lambertian:
            raise TlsnoiseError(
                "an intensity-dependent range noise needs intensity_lambertian=True (constant "
                "intensities carry no information)",
                field="range_intensity_b",
            )
        if self.time_model not in TIME_MODELS:
            raise TlsnoiseError(
                f"must be one of {', '.join(TIME_MODELS)}, got {self.time_model!r}", field="time_model"
            )
        if self.time_model == "continuous" and not (
            math.isfinite(self.mirror_rev_per_s) and self.mirror_rev_per_s > 0
        ):
            raise TlsnoiseError("must be a positive speed [rev/s]", field="mirror_rev_per_s")
        if not (math.isfinite(self.surface_sigma) and 0 <= self.surface_sigma < 0.01):
            raise TlsnoiseError(f"must lie in [0, 0.01) m, got {self.surface_sigma}", field="surface_sigma")
        if not (math.isfinite(self.surface_length) and 1e-4 <= self.surface_length <= 10.0):
            raise TlsnoiseError(
                f"must lie in [0.1 mm, 10 m], got {self.surface_length} m", field="surface_length"
            )
        if self.freeform is not None:
            self.freeform.validate(self.width, self.height)
        if not (math.isfinite(self.checker) and 0 <= self.checker <= max(self.width, self.height)):
            raise TlsnoiseError(
                f"must lie in [0, the panel's size] m (0: no checkerboard), got {self.checker}",
                field="checker",
            )
        if not (math.isfinite(self.dark_range_offset) and abs(self.dark_range_offset) < 0.01):
            raise TlsnoiseError(
                f"must lie within +-10 mm, got {self.dark_range_offset} m", field="dark_range_offset"
            )
        if not (math.isfinite(self.dark_noise_factor) and 0 < self.dark_noise_factor <= 10):
            raise TlsnoiseError(
                f"must lie in (0, 10], got {self.dark_noise_factor}", field="dark_noise_factor"
            )
        if self.checker == 0 and (self.dark_range_offset != 0 or self.dark_noise_factor != 1):
            raise TlsnoiseError(
                "a dark fields' offset or noise needs dark fields: give a checkerboard (checker > 0)",
                field="checker",
            )
        if self.outlier_radius < 0:
            raise TlsnoiseError("must be >= 0", field="outlier_radius")
        lo, hi = self.outlier_offset
        if not 0 < lo <= hi:
            raise TlsnoiseError("expected 0 < low <= high [m]", field="outlier_offset")

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain JSON values (the truth file)."""
        d = asdict(self)
        d["f_laser_hz"] = self.resolved_f_laser()
        return d


@dataclass
class SimulatedScan:
    """A simulated scan with its truth."""

    scan: Scan
    truth: dict[str, Any]
    polar_true: dict[str, NDArray[np.float64]]
    polar_noisy: dict[str, NDArray[np.float64]]
    noise: dict[str, NDArray[np.float64]]
    outlier: NDArray[np.bool_]


def _rotation(yaw: float, pitch: float) -> NDArray[np.float64]:
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry


# peak memory of a simulation per grid cell (measured with tracemalloc: 218 B on a 1 m panel at 5 m)
BYTES_PER_CELL = 240


def samples_per_line(f_laser: float, mirror_rev_per_s: float) -> int:
    """Laser samples in one mirror revolution, ``round(f_laser / mirror_rev_per_s)`` (the time from one
    line to the next in samples)."""
    return max(1, round(f_laser / mirror_rev_per_s))


def continuous_flicker(
    H: float | None, d: float | None, n_cols: int, n_rows: int, per_line: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Unit-variance flicker noise as one process in time, sampled where the grid's cells are: cell
    ``(j, i)`` is sample ``j * per_line + i`` of one fGn (``H``) or stationary power-law (``d``) series
    (Davies-Harte over the whole scan).  Shape ``(n_cols, n_rows)``."""
    from scipy.fft import next_fast_len

    n = (n_cols - 1) * per_line + n_rows
    m = next_fast_len(2 * n)  # the circulant of 2 n' samples: a length the FFT is fast at
    while m % 2:
        m = next_fast_len(m + 1)
    n_fast = m // 2
    x = fgn(H, n_fast, 1, rng)[0] if d is None else powerlaw_noise(d, n_fast, 1, rng)[0]
    idx = np.arange(n_cols)[:, None] * per_line + np.arange(n_rows)[None, :]
    return x[idx]


def surface_field(
    width: float, height: float, sigma: float, length: float, seed: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A Gaussian-process surface on the panel: node coordinates ``a`` (across), ``b`` (up) [m] and
    heights ``(len(a), len(b))`` [m] of covariance ``sigma^2 exp(-d^2 / (2 length^2))`` (white noise
    smoothed by a Gaussian kernel of standard deviation ``length / sqrt(2)``, scaled to unit
    variance; nodes ``length / 4`` apart, at least 1/1000 of the panel)."""
    from scipy.ndimage import gaussian_filter

    step = max(length / 4.0, max(width, height) / 1000.0)
    kappa = length / math.sqrt(2.0) / step  # kernel sd in nodes
    pad = math.ceil(4 * kappa) + 1
    na = math.ceil(width / step) + 1
    nb = math.ceil(height / step) + 1
    rng = np.random.default_rng([seed, 7717])
    white = rng.standard_normal((na + 2 * pad, nb + 2 * pad))
    f = gaussian_filter(white, kappa, mode="constant", truncate=4.0)[pad : pad + na, pad : pad + nb]
    delta = np.zeros((2 * pad + 1, 2 * pad + 1))
    delta[pad, pad] = 1.0
    norm = math.sqrt(float(np.sum(gaussian_filter(delta, kappa, mode="constant", truncate=4.0) ** 2)))
    a = -width / 2 + step * np.arange(na)
    b = -height / 2 + step * np.arange(nb)
    return a, b, sigma * f / norm


def simulate_panel(sc: PanelScenario) -> SimulatedScan:
    """Simulate one scan of the panel (see module docstring)."""
    sc.validate()
    f_laser = sc.resolved_f_laser()
    step = angular_step(f_laser, sc.mirror_rev_per_s)
    ff = sc.freeform
    if ff is not None and ff.bump_height and ff.bump_radius < 0.5 * sc.distance * step:
        raise TlsnoiseError(  # a bump between the points deforms none of them
            f"the bump's radius must be at least half the point spacing on the target "
            f"({0.5e3 * sc.distance * step:.3g} mm at this distance and angular step), got "
            f"{1e3 * ff.bump_radius:.3g} mm",
            field="bump_radius",
        )
    rot = _rotation(sc.yaw, sc.pitch)
    n_vec = rot @ np.array([1.0, 0.0, 0.0])
    e_u = rot @ np.array([0.0, 1.0, 0.0])
    e_v = rot @ np.array([0.0, 0.0, 1.0])
    centre = np.array([sc.distance, 0.0, 0.0]) + sc.shift * n_vec
    d = float(n_vec @ centre)

    corners = np.array(
        [centre + a * sc.width / 2 * e_u + b * sc.height / 2 * e_v for a in (-1, 1) for b in (-1, 1)]
    )
    lam_c = np.arctan2(corners[:, 1], corners[:, 0])
    phi_c = np.arctan2(np.hypot(corners[:, 0], corners[:, 1]), corners[:, 2])
    m = sc.margin_cells
    lam0 = (math.floor(lam_c.min() / step) - m) * step
    phi0 = (math.floor(phi_c.min() / step) - m) * step
    n_cols = math.ceil((lam_c.max() - lam0) / step) + m + 1
    n_rows = math.ceil((phi_c.max() - phi0) / step) + m + 1
    check_allocation(
        n_cols * n_rows * BYTES_PER_CELL,
        f"the simulated grid of {n_cols} x {n_rows} cells",
        "a smaller or farther panel, or a coarser preset",
        field="panel",
    )
    lam_grid = lam0 + step * np.arange(n_cols)
    phi_grid = phi0 + step * np.arange(n_rows)
    lam_t, phi_t = np.meshgrid(lam_grid, phi_grid, indexing="ij")  # (n_cols, n_rows)

    u = polar_to_cartesian(1.0, phi_t, lam_t)
    cosang = u @ n_vec
    with np.errstate(divide="ignore", invalid="ignore"):
        r_t = np.where(cosang > 0, d / cosang, np.inf)
    p = u * np.where(np.isfinite(r_t), r_t, 0.0)[..., None]
    a = (p - centre) @ e_u
    b = (p - centre) @ e_v
    inside = np.isfinite(r_t) & (np.abs(a) <= sc.width / 2) & (np.abs(b) <= sc.height / 2)
    r_t = np.where(inside, r_t, sc.distance)
    gp = None
    if sc.surface_sigma > 0:
        from scipy.interpolate import RegularGridInterpolator

        ga, gb, hgt = surface_field(sc.width, sc.height, sc.surface_sigma, sc.surface_length, sc.surface_seed)
        interp = RegularGridInterpolator((ga, gb), hgt, bounds_error=False, fill_value=0.0)

        def gp(a, b):
            return interp(np.stack([np.clip(a, ga[0], ga[-1]), np.clip(b, gb[0], gb[-1])], -1))

    if sc.freeform is not None:
        ff = sc.freeform

        def away(a, b):
            return (0.0 if gp is None else gp(a, b)) - ff.towards(a, b)

        r_t = np.where(inside, intersect(u, n_vec, centre, e_u, e_v, away), r_t)
    elif gp is not None:
        # the surface moves the point along the normal by h: along the ray by h / cos(incidence)
        h = np.where(inside, gp(a, b), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r_t = np.where(inside, r_t + h / cosang, r_t)

    rng = np.random.default_rng(sc.seed)
    noise: dict[str, NDArray[np.float64]] = {}
    nz = sc.noise
    per_line = samples_per_line(f_laser, sc.mirror_rev_per_s)
    if sc.time_model == "continuous":
        check_allocation(
            (n_cols - 1) * per_line * CONTINUOUS_BYTES_PER_SAMPLE,
            f"a flicker process over {n_cols} lines of {per_line} samples",
            "a narrower panel (fewer lines) or time_model 'lines_independent'",
            field="time_model",
        )

    def flicker(ch: ChannelNoise) -> NDArray[np.float64]:
        """A unit-variance FN part of the grid's shape ``(n_cols, n_rows)``."""
        if sc.time_model == "continuous":
            return continuous_flicker(ch.H, ch.d, n_cols, n_rows, per_line, rng)
        return fgn(ch.H, n_rows, n_cols, rng) if ch.d is None else powerlaw_noise(ch.d, n_rows, n_cols, rng)

    fn: dict[str, NDArray[np.float64] | None] = {c: None for c in CHANNELS}
    if sc.rho_phi_lam != 0.0 and (nz["phi"].R > 0 or nz["lam"].R > 0):
        f1, f2 = flicker(nz["phi"]), flicker(nz["phi"])
        rho = sc.rho_phi_lam
        fn["phi"], fn["lam"] = f1, rho * f1 + math.sqrt(1.0 - rho * rho) * f2
    for c in CHANNELS:
        ch = nz[c]
        if fn[c] is None and ch.R > 0 and sc.time_model == "continuous":
            fn[c] = flicker(ch)
        noise[c] = mixed_noise(ch.sigma, ch.R, n_rows, n_cols, rng, H=ch.H, d=ch.d, fn=fn[c])

    # range noise that grows with incidence and falls with intensity (docs/method.md, step 9):
    # sigma_r,i = sigma_r (cos alpha_i)^-kappa (I_i / 0.43)^b, intensity I = 0.43 cos alpha
    # (Lambertian) when asked for: sigma_r is the range noise at normal incidence
    cos_inc = np.clip(np.abs(cosang), 1e-3, 1.0)
    intensity = np.where(inside, 0.43 * cos_inc if sc.intensity_lambertian else 0.43, 0.5)
    if sc.range_incidence_kappa or sc.range_intensity_b:
        g = cos_inc ** (-sc.range_incidence_kappa)
        if sc.range_intensity_b:
            g = g * (intensity / 0.43) ** sc.range_intensity_b
        noise["r"] = noise["r"] * np.where(inside, g, 1.0)
    offset = 0.0
    dark = np.zeros_like(inside)
    if sc.checker > 0:
        fa = np.floor((a + sc.width / 2) / sc.checker)
        fb = np.floor((b + sc.height / 2) / sc.checker)
        dark = inside & ((fa + fb) % 2 == 1)
        intensity = np.where(dark, DARK_SHARE * intensity, intensity)
        noise["r"] = np.where(dark, sc.dark_noise_factor * noise["r"], noise["r"])
        offset = np.where(dark, sc.dark_range_offset, 0.0)
    outlier = np.zeros_like(inside)
    if sc.outlier_radius > 0:
        outlier = inside & (a * a + b * b <= sc.outlier_radius**2)
        k = int(outlier.sum())
        lo, hi = sc.outlier_offset
        off = rng.uniform(lo, hi, k) * rng.choice([-1.0, 1.0], k)
        noise["r"] = noise["r"].copy()
        noise["r"][outlier] += off

    r = r_t + noise["r"] + offset  # the dark fields' offset: a systematic, not in the noise
    phi = phi_t + noise["phi"]
    lam = lam_t + noise["lam"]
    xyz = polar_to_cartesian(r, phi, lam)
    xyz[~inside] = 0.0
    intensity[outlier] = 1.0
    meta = ScanMeta(source="simulated", format="simulated", f_laser_hz=f_laser, preset=sc.preset)
    scan = Scan(xyz, inside, intensity, None, meta)
    truth = {
        "schema": "tlsnoise.truth/1",
        "tlsnoise_version": __version__,
        "scenario": sc.to_dict(),
        "plane": {"normal": n_vec.tolist(), "d": d},
        "panel_axes": {"u": e_u.tolist(), "v": e_v.tolist(), "centre": centre.tolist()},
        "grid": {
            "n_cols": int(n_cols),
            "n_rows": int(n_rows),
            "step_rad": step,
            "lam0": float(lam0),
            "phi0": float(phi0),
        },
        "time": {
            "model": sc.time_model,
            "T_line_s": 1.0 / sc.mirror_rev_per_s,
            "samples_per_line": per_line,
            "formula": "t = line * T_line + row / f_laser",
        },
        "surface": {
            "sigma_m": sc.surface_sigma,
            "length_m": sc.surface_length,
            "covariance": "gaussian: sigma^2 exp(-d^2 / (2 length^2)) in the panel's coordinates",
            "seed": sc.surface_seed,
        }
        if sc.surface_sigma > 0
        else None,
        "freeform": None if sc.freeform is None else asdict(sc.freeform),
        "checker": {
            "field_m": sc.checker,
            "dark_range_offset_m": sc.dark_range_offset,
            "dark_noise_factor": sc.dark_noise_factor,
            "dark_intensity_share": DARK_SHARE,
            "n_dark": int(dark.sum()),
        }
        if sc.checker > 0
        else None,
        "n_valid": int(inside.sum()),
        "n_outliers": int(outlier.sum()),
        "f_laser_hz": f_laser,
        "units": "metres, radians, seconds",
    }
    return SimulatedScan(
        scan,
        truth,
        {"r": r_t, "phi": phi_t, "lam": lam_t},
        {"r": r, "phi": phi, "lam": lam},
        noise,
        outlier,
    )


def write_simulation(
    sim: SimulatedScan,
    out: str | Path,
    precision: int = 6,
    force: bool = False,
    ascii_step: float | None = None,
) -> dict[str, Path]:
    """Write ``<out>.ptx``, ``<out>.npz`` (noise-free and noisy polar observations, noise, masks, and
    the ``line, row, r, phi, lam`` columns of the valid cells so that it reads as a scan) and
    ``<out>.truth.json``, all together (:class:`~tlsnoise.io.transaction.OutputFiles`: an existing
    file that tlsnoise did not write is replaced only with ``force``); returns their paths.
    ``out`` may end in ``.ptx``.  ``ascii_step`` [m]: also ``<out>.txt``, the scan as a Z+F ASCII
    export without indices, rounded to that step (:func:`tlsnoise.io.ascii.write_ascii`)."""
    from ..io.transaction import OutputFiles

    if not (isinstance(precision, int) and 0 <= precision <= 12):
        raise TlsnoiseError(f"precision must be an integer in 0..12, got {precision!r}", field="precision")
    out = Path(out)
    base = out.with_suffix("") if out.suffix.lower() == ".ptx" else out
    paths = {
        "ptx": base.with_name(base.name + ".ptx"),
        "npz": base.with_name(base.name + ".npz"),
        "truth": base.with_name(base.name + ".truth.json"),
    }
    if ascii_step is not None:
        paths["ascii"] = base.with_name(base.name + ".txt")
    arrays = {f"grid_{k}_true": v for k, v in sim.polar_true.items()}
    arrays.update({f"grid_{k}": v for k, v in sim.polar_noisy.items()})
    arrays.update({f"noise_{k}": v for k, v in sim.noise.items()})
    arrays["valid"] = sim.scan.valid
    arrays["outlier"] = sim.outlier
    col, row = np.nonzero(sim.scan.valid)  # the scan as columns (tlsnoise.io.text.read_npz)
    arrays["line"], arrays["row"] = col, row
    for k, v in sim.polar_noisy.items():
        arrays[k] = v[col, row]
    truth = dict(sim.truth)
    truth["files"] = {k: p.name for k, p in paths.items()}
    with OutputFiles(paths.values(), force=force) as files:
        write_ptx(files.tmp(paths["ptx"]), sim.scan, precision=precision)
        with open(files.tmp(paths["npz"]), "wb") as fh:
            np.savez(fh, **arrays)
        write_json(files.tmp(paths["truth"]), truth)
        if ascii_step is not None:
            from ..io.ascii import write_ascii

            write_ascii(files.tmp(paths["ascii"]), sim.scan, ascii_step)
    return paths
