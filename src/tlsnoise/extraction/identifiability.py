"""What the residuals can contain: shares of each noise source per residual channel (docs/method.md,
step 6).

With one condition per point, every residual of point ``i`` is a multiple of the same misclosure:
``v_c,i = -(s_c^2 B_c,i / M_i) w_i`` with ``M_i = sum_s B_s,i^2 s_s^2``, and source ``s`` contributes
the share ``B_s,i^2 s_s^2 / M_i`` of ``var(w_i)``.  Over a set of points the share of source ``s`` in the
variance of residual channel ``c`` is

    share(c, s) = sum_i k_c,i^2 B_s,i^2 s_s^2 / sum_i k_c,i^2 M_i,   k_c,i = s_c^2 B_c,i / M_i.

For a panel facing the scanner ``B_phi ~ r cos(phi)`` and ``B_lam ~ -r sin(phi) sin(lam)`` are small,
so the angle residual series mostly carry the range noise, rescaled by geometry; a tilted target
raises the angle shares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["Identifiability", "ShareSums", "identifiability"]

from ..observations import CHANNELS as SOURCES


@dataclass(frozen=True)
class Identifiability:
    """Shares of the noise sources, for the scan and per line.

    Attributes
    ----------
    misclosure
        ``{source: share of var(w)}`` pooled over the scan.
    channels
        ``{channel: {source: share}}`` pooled over the scan.
    per_line
        ``{channel: {source: (n_lines,) shares}}`` for the lines in ``columns``.
    columns
        Column index of each entry of ``per_line``.
    warnings
        Human-readable warnings: every residual channel whose own source is a minority, with the
        source that dominates it.
    """

    misclosure: dict[str, float]
    channels: dict[str, dict[str, float]]
    per_line: dict[str, dict[str, NDArray[np.float64]]]
    columns: NDArray[np.int64]
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The shares per residual channel and source, and the warnings (``result.json``
        ``identifiability``)."""
        return {
            "misclosure": self.misclosure,
            **{c: dict(v) for c, v in self.channels.items()},
            "warnings": list(self.warnings),
        }


def identifiability(
    B: NDArray[np.float64],
    variances: NDArray[np.float64],
    columns: NDArray[np.int64] | None = None,
    warn_below: float = 0.5,
    chunk: int = 1 << 18,
) -> Identifiability:
    """Shares of each source in each residual channel.

    Parameters
    ----------
    B
        ``(m, 3)`` condition Jacobian ``n^T dP/d(r, phi, lam)`` at the points.
    variances
        ``(m, 3)`` prior variances of ``(r, phi, lam)``.
    columns
        Line (column) of each point, for the per-line shares.
    warn_below
        Warn when an angle channel's own source explains less than this share of it.
    """
    B = np.asarray(B, float)
    s2 = np.broadcast_to(np.asarray(variances, float), B.shape)
    cols = None if columns is None else np.asarray(columns)
    acc = ShareSums()
    for a in range(0, B.shape[0], chunk):
        acc.add(B[a : a + chunk], s2[a : a + chunk], None if cols is None else cols[a : a + chunk])
    return acc.result(per_line=columns is not None, warn_below=warn_below)


class ShareSums:
    """Running sums of :func:`identifiability`, fed block by block (no ``(m, 3, 3)`` table is formed).

    ``add(B, variances, columns)`` for each block of points, then :meth:`result`.
    """

    def __init__(self) -> None:
        self.mis = np.zeros(3)
        self.M_sum = 0.0
        self.num = np.zeros((3, 3))  # (channel, source)
        self.den = np.zeros(3)
        self.line_den = np.zeros((0, 3))  # indexed by column number
        self.line_num = np.zeros((0, 3, 3))
        self.seen = np.zeros(0, bool)

    def add(self, B: NDArray[np.float64], s2: NDArray[np.float64], columns: NDArray | None) -> None:
        """Add the contributions of one block of points."""
        s2 = np.broadcast_to(s2, B.shape)
        contrib = B * B * s2  # (m, 3): B_s^2 s_s^2
        M = contrib.sum(axis=1)
        self.mis += contrib.sum(axis=0)
        self.M_sum += float(M.sum())
        k2 = (s2 * B / M[:, None]) ** 2  # (m, 3): k_c^2
        den = k2 * M[:, None]  # (m, c)
        self.den += den.sum(axis=0)
        self.num += k2.T @ contrib  # sum_i k_c,i^2 B_s,i^2 s_s^2
        if columns is None or len(columns) == 0:
            return
        cols = np.asarray(columns, np.int64)
        size = int(cols.max()) + 1
        if size > self.seen.size:
            grow = size - self.seen.size
            self.line_den = np.concatenate([self.line_den, np.zeros((grow, 3))])
            self.line_num = np.concatenate([self.line_num, np.zeros((grow, 3, 3))])
            self.seen = np.concatenate([self.seen, np.zeros(grow, bool)])
        self.seen[:size] |= np.bincount(cols, minlength=size) > 0
        for ci in range(3):
            self.line_den[:size, ci] += np.bincount(cols, den[:, ci], minlength=size)
            for si in range(3):
                self.line_num[:size, ci, si] += np.bincount(cols, k2[:, ci] * contrib[:, si], minlength=size)

    def result(self, per_line: bool = True, warn_below: float = 0.5) -> Identifiability:
        """The shares from the sums added so far."""
        mis = self.mis / self.M_sum
        chans = {}
        for ci, c in enumerate(SOURCES):
            tot = self.den[ci]
            chans[c] = {
                s: float(self.num[ci, si] / tot) if tot > 0 else float("nan") for si, s in enumerate(SOURCES)
            }
        per: dict[str, dict[str, NDArray[np.float64]]] = {c: {} for c in SOURCES}
        cols = np.flatnonzero(self.seen).astype(np.int64) if per_line else np.zeros(0, np.int64)
        if per_line:
            den = self.line_den[cols]
            num = self.line_num[cols]
            for ci, c in enumerate(SOURCES):
                for si, s in enumerate(SOURCES):
                    with np.errstate(invalid="ignore", divide="ignore"):
                        per[c][s] = num[:, ci, si] / den[:, ci]
        return _finish(mis, chans, per, cols, warn_below)


NAMES = {"r": "range", "phi": "phi encoder", "lam": "lam encoder"}


def _finish(mis, chans, per_line, cols, warn_below) -> Identifiability:
    """The warnings: every residual channel whose own source explains less than ``warn_below`` of
    its variance, naming the source that dominates it."""
    warnings = []
    for c in SOURCES:
        own = chans[c][c]
        if own < warn_below:
            dom = max((s for s in SOURCES if s != c), key=lambda s: chans[c][s])
            shares = ", ".join(f"{NAMES[s]} {100 * chans[c][s]:.3g} %" for s in SOURCES)
            hint = (
                "a target facing the scanner more squarely (less tilt) or nearer raises the range share"
                if c == "r"
                else "a tilted target raises the angle share (tlsnoise plan shows which tilt)"
            )
            warnings.append(
                f"the {c} residuals carry mostly other noise: {NAMES[c]} {100 * own:.2g} % of their "
                f"variance, {NAMES[dom]} {100 * chans[c][dom]:.3g} % ({shares}); their noise estimates "
                f"describe the {NAMES[dom]} noise rescaled by geometry. {hint[0].upper() + hint[1:]}."
            )
    return Identifiability(
        {s: float(v) for s, v in zip(SOURCES, mis, strict=True)}, chans, per_line, cols, warnings
    )
