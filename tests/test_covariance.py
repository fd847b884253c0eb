"""Covariance models (corrected Eq. 7, Eq. 5, Eq. 6) and the structured linear algebra."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import toeplitz

from tlsnoise.errors import TlsnoiseError, TlsnoiseWarning
from tlsnoise.model import StochasticModel, toeplitz_logdet, toeplitz_matvec, toeplitz_solve
from tlsnoise.model.linalg import BlockToeplitz
from tlsnoise.model.observation import LineBlockCovariance
from tlsnoise.model.stochastic import (
    ChannelModel,
    channel_first_column,
    cross_first_column,
    williams_covariance,
)


def model(cross: float = 0.3e-10, r_c: float = 0.6) -> StochasticModel:
    return StochasticModel(
        {
            "r": ChannelModel(3e-4, 0.6, 0.95),
            "phi": ChannelModel(1e-5, 0.6, 0.9),
            "lam": ChannelModel(1e-5, 0.5, 0.8),
        },
        cross,
        r_c,
    )


def test_channel_entries_by_hand():
    c = channel_first_column(2.0, 0.6, 4, H=0.75)
    # C(0) = s^2 [R + (1 - R)] = 4;  C(1) = 4 * 0.6 * 0.5 (2^1.5 - 2);  C(2) = ...(3^1.5 - 2 * 2^1.5 + 1)
    assert c[0] == pytest.approx(4.0)
    assert c[1] == pytest.approx(4 * 0.6 * 0.5 * (2**1.5 - 2))
    assert c[2] == pytest.approx(4 * 0.6 * 0.5 * (3**1.5 - 2 * 2**1.5 + 1))
    assert c[3] == pytest.approx(4 * 0.6 * 0.5 * (4**1.5 - 2 * 3**1.5 + 2**1.5))
    w = channel_first_column(1.5, 0.0, 3, H=0.9)
    np.testing.assert_allclose(w, [2.25, 0, 0])
    np.testing.assert_allclose(cross_first_column(2.0, 0.5, 4), [2.0, 1.0, 0.5, 0.25])
    p = channel_first_column(1.0, 1.0, 3, d=0.25, fn_model="powerlaw")
    # Hosking: rho(1) = d / (1 - d), rho(2) = rho(1) (1 + d) / (2 - d)
    np.testing.assert_allclose(p, [1.0, 0.25 / 0.75, 0.25 / 0.75 * 1.25 / 1.75])


def test_H_clipped_with_warning():
    with pytest.warns(TlsnoiseWarning, match="clipped to H_max"):
        c = channel_first_column(1.0, 1.0, 5, H=0.999)
    np.testing.assert_allclose(c, channel_first_column(1.0, 1.0, 5, H=0.99))


def test_williams_nonstationary():
    S = williams_covariance(1.0, 0.7, 0.5, 50)
    assert np.allclose(S, S.T) and np.linalg.eigvalsh(S)[0] > 0
    assert S[0, 0] < S[-1, -1]
    assert np.mean(np.diag(S)) == pytest.approx(1.0)


def test_toeplitz_algebra_against_dense(rng):
    n = 400
    c = channel_first_column(1.3, 0.7, n, H=0.93)
    T = toeplitz(c)
    b = rng.standard_normal(n)
    # agreement with dense NumPy to 1e-10 relative (to the largest entry)
    Tb = T @ b
    assert np.max(np.abs(toeplitz_matvec(c, b) - Tb)) <= 1e-10 * np.max(np.abs(Tb))
    ref = np.linalg.solve(T, b)
    for method in ("levinson", "dense", "auto"):
        assert np.max(np.abs(toeplitz_solve(c, b, method) - ref)) <= 1e-10 * np.max(np.abs(ref))
    ld = np.linalg.slogdet(T)[1]
    assert toeplitz_logdet(c, "durbin") == pytest.approx(ld, rel=1e-10)
    assert toeplitz_logdet(c, "dense") == pytest.approx(ld, rel=1e-10)


def test_block_operator_and_pcg(rng):
    n = 300
    m = model()
    op = m.operator(n)
    S = op.dense()
    assert np.allclose(S, S.T)
    x = rng.standard_normal(3 * n)
    np.testing.assert_allclose(op.matvec(x), S @ x, rtol=1e-10, atol=1e-10 * np.abs(S @ x).max())
    y = op.solve(x, "pcg", rtol=1e-12)
    ref = np.linalg.solve(S, x)
    np.testing.assert_allclose(y, ref, rtol=1e-6, atol=1e-8 * np.abs(ref).max())
    assert op.last_iterations[0] < 60  # the circulant preconditioner works: few iterations for 900 unknowns
    np.testing.assert_allclose(op.solve(x, "dense"), ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_orderings_and_blocks():
    m = model()
    n = 5
    A = m.dense(n, ordering="channel")
    B = m.dense(n, ordering="point")
    # point ordering: entry (3 i + c, 3 j + d) = channel ordering (c n + i, d n + j)
    for i, j, c, d in [(0, 1, 1, 2), (2, 4, 0, 0), (3, 3, 2, 1)]:
        assert B[3 * i + c, 3 * j + d] == A[c * n + i, d * n + j]
    assert A[n + 1, 2 * n + 3] == pytest.approx(0.3e-10 * 0.6**2)  # cross block, lag 2
    assert A[0, n] == 0.0  # range uncorrelated with the angles
    ang = m.dense(n, ("phi", "lam"))
    assert ang.shape == (2 * n, 2 * n)


def test_spd_check_and_shrink():
    bad = model(cross=2e-10, r_c=0.9)  # |cross| > sqrt(var_phi var_lam)
    with pytest.raises(TlsnoiseError, match=r"not positive definite.*shrink"):
        bad.check_spd(50)
    bad.shrink_cross(0.1).check_spd(50)
    model().check_spd(50)


def test_spd_check_by_groups_of_coupled_channels_is_the_whole_matrix_check():
    """check_spd factorises the range block and the coupled angle blocks separately: the smallest
    eigenvalue it finds is that of the whole matrix (block diagonal after a permutation)."""
    from tlsnoise.model.stochastic import _coupled, _smallest_if_not_pd

    for cross, expect_pd in ((2e-10, False), (2e-11, True)):
        C = model(cross=cross, r_c=0.9).correlation_blocks(60)
        assert _coupled(C) == [[0], [1, 2]]
        whole = np.linalg.eigvalsh(BlockToeplitz(C).dense())[0]
        by_group = min(_smallest_if_not_pd(C[np.ix_(g, g)]) for g in _coupled(C))
        if expect_pd:
            assert whole > 0 and by_group == np.inf
        else:
            assert whole < 0 and by_group == pytest.approx(whole, rel=1e-9, abs=1e-12)


def test_from_model_file_dict():
    doc = {
        "channels": {
            "r": {"sigma": 3e-4, "R": 0.5, "H": 0.9, "fn_model": "fgn"},
            "phi": {"sigma": 1e-5, "R": 0.2, "H": 0.8},
            "lam": {"sigma": 1e-5, "R": 0.1, "H": 0.7},
        },
        "cross": {"sigma2_phi_lam": 1e-11, "r_c": 0.4},
    }
    m = StochasticModel.from_dict(doc)
    assert m.channels["phi"].R == 0.2 and m.r_c == 0.4
    d = m.diagonal().dense(4)
    np.testing.assert_allclose(d, np.diag(np.diag(d)))


def test_line_block_covariance_matches_dense(rng):
    m = model()
    cols = np.array([0] * 6 + [1] * 4)
    rows = np.array([0, 1, 2, 5, 6, 7, 3, 4, 5, 6])  # a gap of 2 rows in line 0
    B = rng.standard_normal((10, 3))
    cov = LineBlockCovariance(m, cols, rows)
    # dense reference: Q ordered by point, lines independent, lag = |row_i - row_j|
    Q = np.zeros((30, 30))
    blocks = m.blocks(8)
    for i in range(10):
        for j in range(10):
            if cols[i] == cols[j]:
                Q[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = blocks[:, :, abs(rows[i] - rows[j])]
    Bbig = np.zeros((10, 30))
    for i in range(10):
        Bbig[i, 3 * i : 3 * i + 3] = B[i]
    M = Bbig @ Q @ Bbig.T
    y = rng.standard_normal(10)
    np.testing.assert_allclose(cov.solve_M(B, y), np.linalg.solve(M, y), rtol=1e-8)
    k = rng.standard_normal(10)
    np.testing.assert_allclose(cov.qbt(B, k).ravel(), Q @ Bbig.T @ k, rtol=1e-10, atol=1e-22)


def test_model_files_are_always_usable():
    """A cross block too strong for the channel blocks is shrunk to the largest factor that passes
    the vcm check (recorded), a usable one is left as it is."""
    from tlsnoise.model.schema import usable_model
    from tlsnoise.model.stochastic import StochasticModel

    ch = {"sigma": 1e-5, "R": 0.6, "H": 0.95, "d": None, "fn_model": "fgn"}
    doc = {
        "schema": "tlsnoise.model/1",
        "channels": {"r": dict(ch, sigma=3e-4), "phi": dict(ch), "lam": dict(ch)},
        "cross": {"sigma2_phi_lam": 0.99e-10, "r_c": 0.2},
    }
    n = 200
    with pytest.raises(TlsnoiseError, match="positive definite"):
        StochasticModel.from_dict(doc).check_spd(n)
    fixed = usable_model(doc, n)
    f = fixed["cross"]["shrunk_by"]
    assert 0 < f < 1 and fixed["cross"]["sigma2_phi_lam"] == pytest.approx(0.99e-10 * f)
    StochasticModel.from_dict(fixed).check_spd(n)  # passes now
    # the largest such factor, to the bisection's step: 2^-9 more does not pass (the factors that
    # pass form an interval from 0, the matrix being linear in the factor)
    with pytest.raises(TlsnoiseError):
        StochasticModel.from_dict(doc).shrink_cross(min(1.0, f + 2**-9)).check_spd(n)
    assert "shrunk" in fixed["notes"][0]
    weak = dict(doc, cross={"sigma2_phi_lam": 1e-12, "r_c": 0.2})
    assert usable_model(weak, n) is weak


@pytest.mark.parametrize(("h1", "h2"), [(0.85, 0.95), (0.9, 0.99), (0.75, 0.99)])
def test_source_cross_block_within_the_coherence_limit_is_always_positive_definite(h1, h2):
    """The source model bounds rho by the coherence limit of the two H
    (tlsnoise.noise.sources.spectral.coherence_limit), which keeps the flicker spectral matrix
    positive semi-definite at every frequency; the VCM of a fitted model then passes the check even
    with no white noise to help (R = 1) and rho at the limit, for short and long lines.  Beyond the
    limit (1.3 times it) the check fails: the bound is the one that matters."""
    from tlsnoise.model.stochastic import ChannelModel
    from tlsnoise.noise.sources.spectral import coherence_limit

    lim = 0.999 * coherence_limit(h1, h2)
    chans = {
        "r": ChannelModel(3e-4, 0.5, 0.9),
        "phi": ChannelModel(1e-5, 1.0, h1),
        "lam": ChannelModel(2e-5, 1.0, h2),
    }
    for n in (64, 311, 1200):
        StochasticModel(chans, rho=lim).check_spd(n, ("phi", "lam"))
    with pytest.raises(TlsnoiseError, match="not positive definite"):
        StochasticModel(chans, rho=min(1.3 * lim, 0.999)).check_spd(300, ("phi", "lam"))
