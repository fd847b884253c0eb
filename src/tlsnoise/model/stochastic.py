"""Covariance models of the three observation channels (docs/method.md, step 10; Kermarrec & Hartmann 2021,
Eq. 5-7, with the corrections listed there).

Per channel ``c`` (corrected Eq. 7):

    C_c(tau) = s_c^2 [ R_c 0.5 (|tau+1|^2H - 2|tau|^2H + |tau-1|^2H) + (1 - R_c) delta(tau) ],  H < 1

(H above ``H_max`` = 0.99 is clipped with a warning), or with the flicker part replaced by the Hosking
power law (``d < 1/2``, scaled to unit variance) or the non-stationary flicker of Williams (2003),
``s^2 U U^T`` with ``U`` lower-triangular Toeplitz of ``h_0 = 1, h_k = h_{k-1} (d + k - 1)/k`` (dense
only; scaled so that its mean variance is 1).  Cross block (Eq. 5): ``C_phi_lam(tau) =
sigma_phi_lam^2 r_c^|tau|``.  The full angle VCM (Eq. 6) is ``[[S_phi, S_phi_lam], [S_phi_lam, S_lam]]``;
with the range channel the 3 x 3 block matrix ``Sigma_(r, phi, lam)`` (range uncorrelated with the
angles unless given).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError, TlsnoiseWarning
from ..noise.acvf import fgn_acvf, hosking_acvf, williams_filter
from .linalg import BlockToeplitz

__all__ = [
    "ChannelModel",
    "StochasticModel",
    "SurfaceModel",
    "TimeModel",
    "channel_first_column",
    "cross_first_column",
]

from ..observations import CHANNELS

H_MAX = 0.99


def channel_first_column(
    sigma: float,
    R: float,
    n: int,
    H: float | None = None,
    d: float | None = None,
    fn_model: str = "fgn",
    H_max: float = H_MAX,
) -> NDArray[np.float64]:
    """First column of a channel's covariance block (stationary models)."""
    if not (sigma > 0 and 0.0 <= R <= 1.0):
        raise TlsnoiseError(f"need sigma > 0 and 0 <= R <= 1, got sigma={sigma}, R={R}", field="model")
    tau = np.arange(n)
    if fn_model == "fgn":
        if H is None or not 0.0 < H < 1.0 + 1e-12:
            raise TlsnoiseError(f"fGn needs 0 < H < 1, got {H}", field="H")
        if H > H_max:
            warnings.warn(
                f"H = {H:.4f} clipped to H_max = {H_max} (H = 1 gives a singular flicker block)",
                TlsnoiseWarning,
                stacklevel=2,
            )
            H = H_max
        fn = fgn_acvf(H, tau)
    elif fn_model == "powerlaw":
        if d is None or not -0.5 < d < 0.5:
            raise TlsnoiseError(f"the stationary power law needs -0.5 < d < 0.5, got {d}", field="d")
        g = hosking_acvf(d, n)
        fn = g / g[0]
    else:
        raise TlsnoiseError(
            f"fn_model must be 'fgn' or 'powerlaw' (Toeplitz), got {fn_model!r}", field="fn_model"
        )
    c = sigma * sigma * R * fn
    c[0] += sigma * sigma * (1.0 - R)
    return c


def williams_covariance(sigma: float, R: float, d: float, n: int) -> NDArray[np.float64]:
    """Dense non-stationary flicker + white covariance ``s^2 [R U U^T / mean diag + (1 - R) I]``."""
    h = williams_filter(d, n)
    from scipy.linalg import toeplitz

    U = np.tril(toeplitz(h))
    F = U @ U.T
    F /= np.mean(np.diag(F))
    return sigma * sigma * (R * F + (1.0 - R) * np.eye(n))


def cross_first_column(sigma2: float, r_c: float, n: int) -> NDArray[np.float64]:
    """``sigma_phi_lam^2 r_c^|tau|`` (Eq. 5)."""
    if not 0.0 <= r_c <= 1.0:
        raise TlsnoiseError(f"r_c must lie in [0, 1], got {r_c}", field="r_c")
    return sigma2 * r_c ** np.arange(n, dtype=float)


@dataclass(frozen=True)
class ChannelModel:
    """One channel's noise: ``sigma`` [m or rad], the flicker share ``R`` of the variance and the
    flicker part's exponent (``H`` of fGn, or ``d`` of a power law, ``fn_model``); the covariance of
    Eq. 7 corrected, ``sigma^2 [(1 - R) delta(tau) + R gamma(tau)]``."""

    sigma: float
    R: float = 0.0
    H: float | None = 0.95
    d: float | None = None
    fn_model: str = "fgn"

    def first_column(self, n: int) -> NDArray[np.float64]:
        """The first column (lags ``0 .. n - 1``) of this channel's Toeplitz block."""
        return channel_first_column(self.sigma, self.R, n, self.H, self.d, self.fn_model)


TIME_MODELS = ("lines_independent", "continuous")


@dataclass(frozen=True)
class TimeModel:
    """How the noise runs in time (``model.json`` schema 3's ``time``).

    ``"lines_independent"``: each line's noise starts afresh (the paper's per-line VCM);
    ``"continuous"``: each channel's flicker part is one process in time over the scan, the point in
    line ``j``, row ``i`` its sample ``j P + i`` (``P`` = :attr:`samples_per_line`, one line period
    ``T_line`` times ``f_laser``; :mod:`tlsnoise.model.across`).
    """

    kind: str = "lines_independent"
    samples_per_line: float | None = None
    T_line_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in TIME_MODELS:
            raise TlsnoiseError(
                f"the time model must be one of {', '.join(TIME_MODELS)}, got {self.kind!r}",
                field="time.model",
            )
        if self.kind == "continuous" and not (
            self.samples_per_line is not None
            and math.isfinite(self.samples_per_line)
            and self.samples_per_line >= 1
        ):
            raise TlsnoiseError(
                "the continuous time model needs the samples of one line period (T_line * f_laser >= 1), "
                f"got {self.samples_per_line!r}",
                field="time.samples_per_line",
            )

    @property
    def continuous(self) -> bool:
        return self.kind == "continuous"

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.kind, "samples_per_line": self.samples_per_line, "T_line_s": self.T_line_s}


@dataclass(frozen=True)
class SurfaceModel:
    """A repeatable surface on the target (``model.json`` ``surface``, from repeated scans): a Gaussian
    process along the normal, covariance ``sigma^2 exp(-d^2 / (2 length^2))`` [m]
    (:mod:`tlsnoise.noise.surface`)."""

    sigma: float
    length: float


@dataclass(frozen=True)
class StochasticModel:
    """The three channels and the phi/lam cross term; build blocks, dense matrices or operators."""

    channels: dict[str, ChannelModel]
    sigma2_phi_lam: float = 0.0
    r_c: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)
    rho: float = 0.0  # correlation of the phi and lam flicker parts (the source model's cross term)
    time: TimeModel = field(default_factory=TimeModel)
    surface: SurfaceModel | None = None

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> StochasticModel:
        """From a validated ``model.json`` document (:func:`tlsnoise.model.schema.load_model`): schema 3's
        and 2's ``sources`` (the observation noise; the flicker cross term ``rho``; schema 3's
        ``time``, lines independent for the others), or schema 1's ``channels`` (Eq. 5 cross
        block)."""
        two = doc.get("schema") in ("tlsnoise.model/2", "tlsnoise.model/3")
        chans = {}
        for c, ch in doc["sources" if two else "channels"].items():
            chans[c] = ChannelModel(
                float(ch["sigma"]), float(ch["R"]), ch.get("H"), ch.get("d"), ch.get("fn_model", "fgn")
            )
        cross = doc.get("cross") or {}
        meta = {k: doc.get(k) for k in ("f_laser_hz", "preset", "source", "schema", "estimation")}
        meta["se"] = {c: ch.get("se") for c, ch in doc["sources" if two else "channels"].items()}
        meta["origin"] = {c: ch.get("origin") for c, ch in doc["sources" if two else "channels"].items()}
        meta["range_model"] = doc.get("range_model")  # kind, kappa, b (schema 2, 3; compared by deform)
        t = doc.get("time") or {}
        time = TimeModel(t.get("model", "lines_independent"), t.get("samples_per_line"), t.get("T_line_s"))
        sf = doc.get("surface") or {}
        surface = (
            SurfaceModel(float(sf["sigma_m"]), float(sf["length_m"]))
            if sf.get("detected") and sf.get("sigma_m") and sf.get("length_m")
            else None
        )
        if two:
            return cls(chans, 0.0, 0.0, meta, float(cross.get("rho") or 0.0), time, surface)
        return cls(
            chans,
            float(cross.get("sigma2_phi_lam") or 0.0),
            float(cross.get("r_c") or 0.0),
            meta,
        )

    def _flicker_cross(self, n: int, unit: bool = False, lag: NDArray | None = None) -> NDArray[np.float64]:
        """``rho sigma_phi sigma_lam sqrt(R_phi R_lam) gamma_Hx(tau)`` at the lags ``0 .. n - 1`` (or
        ``lag``), ``Hx`` the mean of the two H (``unit``: without the sigmas, for
        :meth:`correlation_blocks`)."""
        p, q = self.channels["phi"], self.channels["lam"]
        Hx = min(0.5 * ((p.H or 0.5) + (q.H or 0.5)), H_MAX)
        scale = 1.0 if unit else p.sigma * q.sigma
        tau = np.arange(n) if lag is None else lag
        return self.rho * scale * np.sqrt(p.R * q.R) * fgn_acvf(Hx, tau)

    def diagonal(self) -> StochasticModel:
        """The same variances without any correlation (the usual diagonal model)."""
        return StochasticModel(
            {c: ChannelModel(m.sigma, 0.0, 0.5, None, "fgn") for c, m in self.channels.items()},
            0.0,
            0.0,
            self.meta,
            0.0,
        )

    def shrink_cross(self, factor: float) -> StochasticModel:
        """Scale the phi/lam cross block by ``factor`` in [0, 1] (to restore positive definiteness)."""
        if not 0.0 <= factor <= 1.0:
            raise TlsnoiseError(f"shrink factor must lie in [0, 1], got {factor}", field="shrink")
        return replace(self, sigma2_phi_lam=self.sigma2_phi_lam * factor, rho=self.rho * factor)

    def blocks(self, n: int, channels: tuple[str, ...] = CHANNELS) -> NDArray[np.float64]:
        """``(k, k, n)`` first columns of the blocks of ``channels`` (missing channels: error)."""
        k = len(channels)
        out = np.zeros((k, k, n))
        for i, c in enumerate(channels):
            if c not in self.channels:
                raise TlsnoiseError(f"the model has no channel {c!r}", field="channels")
            out[i, i] = self.channels[c].first_column(n)
        if "phi" in channels and "lam" in channels and self.sigma2_phi_lam != 0.0:
            i, j = channels.index("phi"), channels.index("lam")
            out[i, j] = out[j, i] = cross_first_column(self.sigma2_phi_lam, self.r_c, n)
        if "phi" in channels and "lam" in channels and self.rho != 0.0:
            i, j = channels.index("phi"), channels.index("lam")
            out[i, j] = out[j, i] = out[i, j] + self._flicker_cross(n)
        return out

    def operator(self, n: int, channels: tuple[str, ...] = CHANNELS) -> BlockToeplitz:
        """The block-Toeplitz operator of lines of ``n`` samples
        (:class:`~tlsnoise.model.linalg.BlockToeplitz`)."""
        return BlockToeplitz(self.blocks(n, channels))

    def dense(
        self, n: int, channels: tuple[str, ...] = CHANNELS, ordering: str = "channel"
    ) -> NDArray[np.float64]:
        """The full matrix, ordered by channel (all r, then all phi, ...) or by point (r, phi, lam of
        each point in turn).

        Examples
        --------
        Range noise 0.3 mm, half of it fGn with H 0.9 (corrected Eq. 7): the lag-1 correlation is
        ``R gamma_H(1) = 0.5 * (2^(2H) - 2) / 2``.

        >>> m = StochasticModel.from_dict(
        ...     {"schema": "tlsnoise.model/2", "sources": {"r": {"sigma": 3e-4, "R": 0.5, "H": 0.9}}}
        ... )
        >>> S = m.dense(4, ("r",))
        >>> S.shape, round(float(S[0, 0]) * 1e6 / 9e-2, 12)  # variance [m^2]: 0.3 mm squared
        ((4, 4), 1.0)
        >>> round(float(S[0, 1] / S[0, 0]), 5), round(0.5 * (2**1.8 - 2) / 2, 5)
        (0.37055, 0.37055)
        """
        S = self.operator(n, channels).dense()
        if ordering == "channel":
            return S
        if ordering == "point":
            k = len(channels)
            perm = (np.arange(n)[:, None] + n * np.arange(k)[None, :]).ravel()
            return S[np.ix_(perm, perm)]
        raise TlsnoiseError(f"ordering must be 'channel' or 'point', got {ordering!r}", field="ordering")

    def across_blocks(self, n: int, lines_apart: int, channels: tuple[str, ...] = CHANNELS) -> NDArray:
        """``(k, k, 2 n - 1)``: the covariance of the observations of a line with those of the line
        ``lines_apart`` revolutions later, under the continuous time model (zeros with lines
        independent).  Entry ``[a, b, d + n - 1]`` is that of channel ``a`` at row ``i`` with channel
        ``b`` at row ``i + d`` of the later line: the flicker part at lag ``lines_apart P + d``
        (:mod:`tlsnoise.model.across`); each block is Toeplitz, generated by this sequence."""
        k = len(channels)
        if not self.time.continuous or lines_apart == 0:
            return np.zeros((k, k, 2 * n - 1))
        lag = lines_apart * float(self.time.samples_per_line) + np.arange(-(n - 1), n)
        return self.flicker_across(lag, channels)

    def flicker_across(self, lag: NDArray[np.float64], channels: tuple[str, ...] = CHANNELS) -> NDArray:
        """``(k, k, len(lag))``: the covariance of observations of different lines ``lag`` samples
        apart under the continuous time model, the flicker parts alone (each channel's
        ``sigma^2 R gamma_H(lag)``, the angles' cross term ``rho sigma_phi sigma_lam sqrt(R_phi
        R_lam) gamma_Hx(lag)``; :mod:`tlsnoise.model.across`)."""
        lag = np.asarray(lag, float)
        k = len(channels)
        out = np.zeros((k, k, lag.size))
        for i, c in enumerate(channels):
            m = self.channels[c]
            if m.R > 0:
                if m.fn_model != "fgn":
                    raise TlsnoiseError(
                        f"the continuous time model needs the fGn flicker model ({c}: {m.fn_model})",
                        field=f"sources.{c}.fn_model",
                    )
                out[i, i] = m.sigma**2 * m.R * fgn_acvf(min(float(m.H), H_MAX), lag)
        if "phi" in channels and "lam" in channels and self.rho != 0.0:
            i, j = channels.index("phi"), channels.index("lam")
            out[i, j] = out[j, i] = self._flicker_cross(0, lag=lag)
        return out

    def check_line_period(self, n: int, lines: int, path: str | None = None) -> None:
        """Refuse ``lines`` > 1 consecutive lines of ``n`` observations when a line period of the
        model (file ``path``, for the message) holds fewer samples: consecutive lines would overlap
        in time."""
        P = self.time.samples_per_line
        if lines > 1 and P is not None and P < n:
            raise TlsnoiseError(
                f"the model's line period holds {P:g} samples (time.samples_per_line), fewer than the "
                f"{n} observations asked per line: consecutive lines would overlap in time; choose --n "
                f"of at most {math.floor(P)} (or --lines 1)",
                path=path,
                field="n",
            )

    def dense_lines(
        self, n: int, lines: int, channels: tuple[str, ...] = CHANNELS, ordering: str = "channel"
    ) -> NDArray[np.float64]:
        """The full matrix of ``lines`` consecutive lines of ``n`` observations each (line after line,
        each ordered as :meth:`dense`): the per-line blocks on the diagonal, :meth:`across_blocks`
        off it."""
        self.check_line_period(n, lines)
        k = len(channels)
        D = self.dense(n, channels, ordering)
        size = k * n
        S = np.zeros((lines * size, lines * size))
        i = np.arange(n)
        d = i[None, :] - i[:, None] + n - 1  # (row i of the first line, row i' of the later one)
        for a in range(lines):
            S[a * size : (a + 1) * size, a * size : (a + 1) * size] = D
        for ell in range(1, lines):
            A = self.across_blocks(n, ell, channels)
            blk = np.zeros((size, size))
            for p in range(k):
                for q in range(k):
                    T = A[p, q][d]
                    if ordering == "channel":
                        blk[p * n : (p + 1) * n, q * n : (q + 1) * n] = T
                    else:
                        blk[p::k, q::k] = T
            for a in range(lines - ell):
                b = a + ell
                S[a * size : (a + 1) * size, b * size : (b + 1) * size] = blk
                S[b * size : (b + 1) * size, a * size : (a + 1) * size] = blk.T
        return S

    def correlation_blocks(self, n: int, channels: tuple[str, ...] = CHANNELS) -> NDArray[np.float64]:
        """``(k, k, n)`` first columns of the blocks scaled to unit variance per channel (the matrix
        ``D^-1 S D^-1``, ``D`` the channels' sigmas): free of the metre/radian scales, so that its
        checks cannot overflow or underflow."""
        k = len(channels)
        out = np.zeros((k, k, n))
        for i, c in enumerate(channels):
            if c not in self.channels:
                raise TlsnoiseError(f"the model has no channel {c!r}", field="channels")
            m = self.channels[c]
            out[i, i] = channel_first_column(1.0, m.R, n, m.H, m.d, m.fn_model)
        if "phi" in channels and "lam" in channels and self.sigma2_phi_lam != 0.0:
            i, j = channels.index("phi"), channels.index("lam")
            rho = self.sigma2_phi_lam / self.channels["phi"].sigma / self.channels["lam"].sigma
            out[i, j] = out[j, i] = cross_first_column(rho, self.r_c, n)
        if "phi" in channels and "lam" in channels and self.rho != 0.0:
            i, j = channels.index("phi"), channels.index("lam")
            out[i, j] = out[j, i] = out[i, j] + self._flicker_cross(n, unit=True)
        return out

    def check_spd(self, n: int, channels: tuple[str, ...] = CHANNELS) -> None:
        """Raise with advice when the block matrix of size ``n`` per channel is not positive definite.

        The check is scale-free: it runs on :meth:`correlation_blocks` (unit diagonal; the channels
        differ by many orders of magnitude, metres against radians).  Up to 6,000 rows the dense
        matrix is Cholesky-factorised; above, the block-circulant approximation (T. Chan's) is checked
        frequency by frequency.  The variances themselves must be finite and positive.
        """
        from ..memory import check_allocation

        for c in channels:
            m = self.channels.get(c)
            if m is not None and not (np.isfinite(m.sigma**2) and m.sigma**2 > 0):
                raise TlsnoiseError(
                    f"the variance of channel {c!r} is not a positive finite number (sigma = {m.sigma:g})",
                    field=f"channels.{c}.sigma",
                )
        k = len(channels)
        check_allocation(
            k * k * n * 8 * 6,
            f"the positive-definiteness check of a {k} x {k} block covariance with n = {n}",
            "choose a smaller --n",
            field="n",
        )
        C = self.correlation_blocks(n, channels)
        if not np.isfinite(C).all():
            raise TlsnoiseError(
                "the covariance has non-finite entries (the phi/lam cross block overflows against the "
                "channel blocks): shrink it (shrink_cross / --shrink-cross)",
                field="cross",
            )
        # channels without a cross block to the others (the range) form blocks of their own: the
        # matrix is positive definite when each group of coupled channels is, checked on its own
        lam = math.inf
        for group in _coupled(C):
            lam = min(lam, _smallest_if_not_pd(C[np.ix_(group, group)]))
        if lam == math.inf:
            return
        crossed = "phi" in channels and "lam" in channels and (self.sigma2_phi_lam != 0.0 or self.rho != 0.0)
        if crossed:
            raise TlsnoiseError(
                f"the covariance matrix is not positive definite (smallest eigenvalue of the correlation "
                f"matrix {lam:.3g}); the phi/lam cross block is too strong for the channel blocks: "
                "shrink it (shrink_cross / --shrink-cross)",
                field="cross",
            )
        raise TlsnoiseError(
            f"the covariance of channel(s) {', '.join(channels)} is not positive definite at n = {n} "
            f"(smallest eigenvalue of the correlation matrix {lam:.3g}): the model's autocovariance is "
            "not a valid one at this length; choose a smaller --n",
            field="n",
        )

    def to_dict(self) -> dict[str, Any]:
        """The channels and cross terms as plain numbers (for JSON)."""
        return {
            "channels": {
                c: {"sigma": m.sigma, "R": m.R, "H": m.H, "d": m.d, "fn_model": m.fn_model}
                for c, m in self.channels.items()
            },
            "cross": {"sigma2_phi_lam": self.sigma2_phi_lam, "r_c": self.r_c, "rho": self.rho},
            "time": self.time.to_dict(),
        }


def _coupled(C: NDArray[np.float64]) -> list[list[int]]:
    """The groups of channels joined by non-zero cross blocks of ``C`` ``(k, k, n)`` (the connected
    components of that graph), each in channel order, in the order of their first channel."""
    from scipy.sparse.csgraph import connected_components

    link = np.array([[bool(np.any(C[i, j])) for j in range(C.shape[1])] for i in range(C.shape[0])])
    n, label = connected_components(link, directed=False)
    groups = [[int(i) for i in np.flatnonzero(label == g)] for g in range(n)]
    return sorted(groups, key=lambda g: g[0])


def _smallest_if_not_pd(C: NDArray[np.float64]) -> float:
    """``inf`` when the block Toeplitz matrix of first columns ``C`` is positive definite, else its
    smallest eigenvalue: up to 6,000 rows the dense matrix (a Cholesky factorisation, then the
    eigenvalue), above that the block-circulant approximation (T. Chan's) frequency by frequency."""
    op = BlockToeplitz(C)
    if op.size <= 6000:
        S = op.dense()
        try:
            np.linalg.cholesky(S)
            return math.inf
        except np.linalg.LinAlgError:
            return float(np.linalg.eigvalsh(S)[0])
    _, inv = op._preconditioner()
    ev = np.linalg.eigvalsh(np.linalg.inv(inv))
    return math.inf if np.all(ev > 0) else float(ev.min())
