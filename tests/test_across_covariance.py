"""The covariance across lines under the continuous time model (tlsnoise.model.across,
tlsnoise.model.propagation.continuous_covariance), against dense references and simulation."""

from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.model.across import AcrossLineMoments, dense_across_sum
from tlsnoise.noise.acvf import fgn_acvf


def _rows(seed: int, lines: int = 9, n: int = 20, gaps: bool = True):
    rng = np.random.default_rng(seed)
    cols, rows = [], []
    for j in range(lines):
        if gaps and j == 4:
            continue  # a line off the target: a real time gap
        r = np.arange(3, 3 + n)
        if gaps:
            r = r[rng.random(n) > 0.15]
        cols.append(np.full(r.size, j))
        rows.append(r)
    cols, rows = np.concatenate(cols), np.concatenate(rows)
    E = rng.standard_normal((cols.size, 3, 4))
    return E, cols, rows


@pytest.mark.parametrize("H", [0.6, 0.9, 0.97])
def test_bins_of_one_row_are_exact(H):
    E, cols, rows = _rows(1)
    mom = AcrossLineMoments.build(E, cols, rows, 37.0)  # lines of <= 20 rows: one row per bin
    assert mom.width == 1
    for c in range(3):
        ref = dense_across_sum(E, cols, rows, 37.0, c, H)
        assert np.allclose(mom.fgn_sum(c, c, H), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_cross_pair_is_the_dense_cross_sum():
    E, cols, rows = _rows(2)
    mom = AcrossLineMoments.build(E, cols, rows, 41.0)
    t = cols * 41.0 + rows
    G = fgn_acvf(0.8, t[:, None] - t[None, :])
    G[cols[:, None] == cols[None, :]] = 0.0
    ref = E[:, 1, :].T @ G @ E[:, 2, :] + E[:, 2, :].T @ G @ E[:, 1, :]
    X = mom.fgn_sum(1, 2, 0.8)
    assert np.allclose(X + X.T, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_wide_bins_stay_close_when_the_line_period_is_long():
    """Bins of several rows: between lines gamma changes by (2 - 2H) width / P over a bin."""
    E, cols, rows = _rows(3, lines=12, n=200, gaps=False)
    E = np.abs(E)  # same-sign rows: the sum does not cancel, the relative error is meaningful
    P = 5000.0
    mom = AcrossLineMoments.build(E, cols, rows, P)
    assert mom.width > 1
    ref = dense_across_sum(E, cols, rows, P, 0, 0.9)
    err = np.abs(mom.fgn_sum(0, 0, 0.9) - ref).max() / np.abs(ref).max()
    bound = (2 - 2 * 0.9) * mom.width / (P - 200)  # the first-order change of gamma over a bin
    assert err < bound


def test_a_line_period_shorter_than_the_lines_is_refused():
    E, cols, rows = _rows(4, gaps=False)
    with pytest.raises(TlsnoiseError, match="shorter than"):
        AcrossLineMoments.build(E, cols, rows, 10.0)
