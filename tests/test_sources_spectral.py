"""The source model's likelihood (tlsnoise.noise.sources.spectral, .modulation) against independent
references: the dense quadratic form of every segment's expected periodogram, finite differences of
its derivatives, the exact Gaussian likelihood's differences, and the coherence limit of the cross
term evaluated on the spectral matrix itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _source_cases import SMALL, _exact_values, _small_data
from tlsnoise.noise import sources as S
from tlsnoise.noise.acvf import fgn_acvf
from tlsnoise.noise.sources.data import normalise_intensity
from tlsnoise.noise.sources.params import IDX, Theta
from tlsnoise.noise.sources.spectral import SpectralModel, coherence_limit


def _ragged_data(seed: int = 3, rough: bool = False) -> S.SourceData:
    """Six segments: contiguous and gapped, Jacobians linear, quadratic, oscillating, one crossing
    zero; intensities that scatter (``rough``) or vary smoothly."""
    rng = np.random.default_rng(seed)
    cols, rows, B, ints = [], [], [], []
    for j, n in enumerate((40, 40, 57, 57, 33, 64)):
        t = np.arange(n)
        if j in (1, 3):
            t = np.delete(t, [5, 17, 18])
        x = t / n
        b = np.stack(
            [
                0.9 + 0.05 * x,
                (3 if j % 2 else 40) * (x - 0.5) + 0.3 * np.sin(3 * x * j),
                20 + 5 * x**2 + (0.5 * np.cos(7 * x) if j == 5 else 0.0),
            ],
            axis=1,
        )
        cols += [j] * t.size
        rows += list(t)
        B.append(b)
        ints.append(0.4 + (0.1 * rng.random(t.size) if rough else 0.05 * x))
    w = rng.standard_normal(len(cols))
    data = S.source_data(
        np.array(cols), np.array(rows), w, np.concatenate(B), np.concatenate(ints), 8, max_gap=3
    )
    return normalise_intensity(data)


THETA = Theta.from_sources(
    {"r": (1.0, 0.4, 0.8), "phi": (0.02, 0.6, 0.9), "lam": (0.03, 0.5, 0.7)}, rho=0.3, kappa=0.7, b=-0.4
).values


def _dense_expected(data: S.SourceData, theta: np.ndarray, model: SpectralModel) -> np.ndarray:
    """``a^H Cov(w) a / (2 pi n_o)`` at every row: the covariance of the segment built densely."""
    th = Theta(theta)
    out = np.empty(model.design.n_rows)
    for j in range(data.lengths.size):
        sl = slice(data.starts[j], data.starts[j] + data.lengths[j])
        t = data.pos[sl] if data.pos is not None else np.arange(data.lengths[j])
        span = int(data.span[j])
        li = data.log_int[sl] if data.log_int is not None else 0.0
        g = np.exp(th.kappa * data.log_inc[sl] + th.b * li)
        bs = {"r": data.B[sl, 0] * g, "phi": data.B[sl, 1], "lam": data.B[sl, 2]}
        lag = np.abs(t[:, None] - t[None, :])
        C = np.zeros((t.size, t.size))
        for s in S.SOURCES:
            col = th.c(s) * fgn_acvf(th.H(s), np.arange(span))
            col[0] += th.a(s)
            C += bs[s][:, None] * col[lag] * bs[s][None, :]
        Tx = theta[IDX["c_x"]] * fgn_acvf(0.5 * (th.H("phi") + th.H("lam")), np.arange(span))[lag]
        C += bs["phi"][:, None] * Tx * bs["lam"][None, :] + bs["lam"][:, None] * Tx * bs["phi"][None, :]
        for r in np.flatnonzero(model.design.row_seg == j):
            a = np.exp(-2j * np.pi * model.design.row_k[r] * t / span)
            out[r] = (np.conj(a) @ C @ a).real / (2 * np.pi * t.size)
    return out


def test_expected_periodogram_equals_the_dense_quadratic_form():
    """Both exact forms (the quadratic tables for smooth contiguous segments, lag products for gapped
    or non-quadratic ones) against the dense quadratic form, with the range model's factor and the
    cross term: to 1e-6 (the smooth intensities make the range factor slightly non-quadratic)."""
    data = _ragged_data(rough=False)
    model = SpectralModel.build(data)
    model.lever[:] = 1.0  # the plane's share of the means is not part of the quadratic form
    assert model.design.poly and model.design.lag  # both forms are exercised
    E, _ = model.evaluate(THETA)
    ref = _dense_expected(data, THETA, model)
    np.testing.assert_allclose(E, ref, rtol=1e-6)  # measured 3e-8: exp(b log I) is not quite quadratic


def test_point_to_point_scatter_of_the_modulation_is_an_approximation_of_a_tenth_of_a_percent():
    """Intensities that scatter from point to point (range model b != 0): the quadratic tables take
    the scatter's lag-0 energy exactly and leave its lag products out (measured 5e-4 here)."""
    data = _ragged_data(rough=True)
    model = SpectralModel.build(data)
    model.lever[:] = 1.0
    E, _ = model.evaluate(THETA)
    ref = _dense_expected(data, THETA, model)
    assert np.max(np.abs(E / ref - 1)) < 2e-3


@pytest.mark.parametrize(
    "name", ["a_r", "c_r", "H_r", "a_phi", "H_phi", "H_lam", "c_lam", "c_x", "kappa", "b"]
)
def test_derivatives_equal_central_differences(name):
    data = _ragged_data(rough=True)
    model = SpectralModel.build(data)
    model._range_free = ("kappa", "b")
    _, D = model.evaluate(THETA)
    i = IDX[name]
    h = 1e-6 * max(abs(THETA[i]), 1e-3)
    tp, tm = THETA.copy(), THETA.copy()
    tp[i] += h
    tm[i] -= h
    fd = (model.evaluate(tp, False)[0] - model.evaluate(tm, False)[0]) / (2 * h)
    assert np.max(np.abs(fd - D[:, i])) <= 1e-6 * np.max(np.abs(D[:, i]))


def test_only_the_free_range_parameters_are_differentiated():
    """A fit of the incidence model asks the kappa derivative only: its column is the one of both,
    b's is 0 and every other column is the same (to rounding: the FFTs are batched differently)."""
    data = _ragged_data(rough=True)
    model = SpectralModel.build(data)
    model._range_free = ("kappa", "b")
    E2, D2 = model.evaluate(THETA)
    model._range_free = ("kappa",)
    E1, D1 = model.evaluate(THETA)
    assert np.allclose(E1, E2, rtol=1e-12, atol=0)
    assert np.all(D1[:, IDX["b"]] == 0.0) and np.any(D2[:, IDX["b"]] != 0.0)
    cols = [i for i in range(D1.shape[1]) if i != IDX["b"]]
    scale = np.max(np.abs(D2[:, cols]), axis=0)
    assert np.all(np.max(np.abs(D1[:, cols] - D2[:, cols]), axis=0) <= 1e-12 * np.maximum(scale, 1e-300))


def test_neg2loglik_differences_agree_with_the_exact_likelihood():
    """The Whittle form's ``-2 log L`` is on the exact Gaussian likelihood's scale (the objective
    before was -log L, half of it): its differences between parameter values (sigma x 1.1, R + 0.25,
    H + 0.12 of each source in turn), summed over 8 seeded data sets of 60 segments, agree with those
    of :func:`exact_neg2loglik` within 5 % (measured within 4 %); with 3 % of the samples missing
    within 8 % (measured 6.7 %: the masked periodogram's ordinates are correlated, which the Whittle
    form leaves out)."""
    changes = {"sigma": lambda v: (1.1 * v[0], v[1], v[2]), "R": lambda v: (v[0], v[1] + 0.25, v[2])}
    changes["H"] = lambda v: (v[0], v[1], v[2] + 0.12)
    base = Theta.from_sources(SMALL).values
    for missing, tol in ((0.0, 0.05), (0.03, 0.08)):
        tot: dict[tuple[str, str], list[float]] = {}
        for seed in range(11, 19):
            data = _small_data(seed, k=60, missing=missing)
            model = SpectralModel.build(data)
            w0 = model.neg2loglik(model.evaluate(base, False)[0])
            x0 = S.exact_neg2loglik(_exact_values(base), data)
            for s in S.SOURCES:
                for name, change in changes.items():
                    th = Theta.from_sources({**SMALL, s: change(SMALL[s])}).values
                    acc = tot.setdefault((s, name), [0.0, 0.0])
                    acc[0] += model.neg2loglik(model.evaluate(th, False)[0]) - w0
                    acc[1] += S.exact_neg2loglik(_exact_values(th), data) - x0
        for key, (dw, dx) in tot.items():
            assert dx > 100.0  # changes the data notice
            assert dw == pytest.approx(dx, rel=tol), (missing, key, dw, dx)


def test_coherence_limit_keeps_the_flicker_spectral_matrix_positive():
    """|rho| up to the limit keeps det [[f1, rho fx], [rho fx, f2]] >= 0 at every frequency, beyond it
    some frequency fails; the issue's values (0.86 for H 0.85/0.95, 0.57 for 0.9/0.99, 0.38 for
    0.75/0.99) within 0.01."""
    from tlsnoise.noise.spectra import fgn_sd

    for (h1, h2), lim in (((0.85, 0.95), 0.86), ((0.9, 0.99), 0.57), ((0.75, 0.99), 0.38)):
        rho = coherence_limit(h1, h2)
        assert rho == pytest.approx(lim, abs=0.01)
        w = np.geomspace(1e-9, math.pi, 4000)
        f1, f2, fx = (fgn_sd(w, np.full(1, h)).ravel() for h in (h1, h2, 0.5 * (h1 + h2)))
        assert np.all(f1 * f2 - (rho * fx) ** 2 >= -1e-12 * f1 * f2)
        assert np.any(f1 * f2 - (1.02 * rho * fx) ** 2 < 0)
    assert coherence_limit(0.9, 0.9) == 1.0


def test_the_fit_never_leaves_the_coherence_limit():
    from tlsnoise.noise.sources.spectral import project, rho_bound

    th = THETA.copy()
    th[IDX["H_phi"]], th[IDX["H_lam"]] = 0.75, 0.99
    th[IDX["c_x"]] = 10.0
    p = project(th)
    assert abs(p[IDX["c_x"]]) == pytest.approx(rho_bound(p))
    assert Theta(p).rho <= 0.38 + 0.01


def test_a_smooth_modulation_within_the_polynomial_tolerance_changes_the_likelihood_little():
    """A segment whose Jacobians a quadratic leaves up to POLY_TOL of ``sum b^2`` (a plane seen over
    tens of degrees: the range Jacobian of a floor from 75 to 85 degrees incidence) takes the
    quadratic tables: against the dense quadratic form its expected periodogram stays within 0.5 % at
    every row (measured 0.11 % for shares up to 8e-5) and its -2 log L (``I = E`` of the dense form)
    exceeds its minimum by less than 1e-7 per row (measured 2e-9).  On the simulated hall of
    docs/validation_scene.md, POLY_TOL 1e-4 against 1e-6 moved every estimate by at most 0.014
    standard errors."""
    from tlsnoise.noise.sources.modulation import POLY_TOL, Design

    rng = np.random.default_rng(5)
    n = 301
    cols, rows, B = [], [], []
    shares = []
    for j, curve in enumerate((0.02, 0.035, 0.045, 0.08)):
        x = np.linspace(-1, 1, n)
        inc = np.radians(80 + 5 * x)  # incidence along the line
        b_r = np.cos(inc) ** (-curve * 10)  # a strongly curved, smooth modulation
        b = np.stack([b_r, 30 + 3 * x + curve * 40 * x**3, 25 - 2 * x], axis=1)

        # the share a quartic explains beyond a quadratic, per source
        def explained(V, bb):
            return np.sum((V @ np.linalg.lstsq(V, bb, rcond=None)[0]) ** 2)

        V2, V4 = np.vander(x, 3), np.vander(x, 5)
        sh = max((explained(V4, bb) - explained(V2, bb)) / np.sum(bb**2) for bb in b.T)
        shares.append(sh)
        cols += [j] * n
        rows += list(range(n))
        B.append(b)
    w = rng.standard_normal(len(cols))
    data = S.source_data(np.array(cols), np.array(rows), w, np.concatenate(B), None, 8)
    model = SpectralModel.build(data)
    model.lever[:] = 1.0
    inside = np.array(shares) <= POLY_TOL
    assert inside.any() and (np.array(shares) > 1e-6).any()  # some segments only the new tolerance admits
    in_poly = np.concatenate([g.segs for g in model.design.poly]) if model.design.poly else np.zeros(0, int)
    assert set(np.flatnonzero(inside)) <= set(in_poly.tolist())
    th = THETA.copy()
    th[IDX["kappa"]] = th[IDX["b"]] = 0.0
    E, _ = model.evaluate(th)
    ref = _dense_expected(data, th, model)
    rows_in = np.isin(model.design.row_seg, np.flatnonzero(inside))
    rel = np.abs(E / ref - 1)[rows_in]
    assert rel.max() < 5e-3
    # -2 log L per row at I = E_ref: log E + E_ref / E against its minimum log E_ref + 1
    excess = (np.log(E) + ref / E - np.log(ref) - 1)[rows_in]
    assert excess.mean() < 1e-7
    assert Design.build(data, poly_tol=1e-12).poly == []  # and the exact form is still there for them


def test_the_tables_in_h_equal_the_exact_tables():
    """The quadratic tables as Chebyshev series in H (modulation.HTables) against the tables computed
    exactly at the same H (FFTs of the fGn autocovariance and its H-derivative), for lengths 64-4000
    and H in several intervals at once: values to 1e-9 of the largest entry, derivatives to 1e-6 of
    the largest derivative (the docstring's measured 4e-11 and 1e-8)."""
    from tlsnoise.noise.acvf import fgn_acvf_dH
    from tlsnoise.noise.sources.modulation import HTables, PolyLength, _poly_lag_products

    poly, row = [], 0
    for n in (64, 311, 1000, 4000):
        nf = (n - 1) // 2
        poly.append(PolyLength(n, np.arange(1), slice(row, row + nf + 1), _poly_lag_products(n), nf))
        row += nf + 1
    tab = HTables(poly)
    Hs = [0.42, 0.77, 0.905, 0.93, 0.987]
    got = tab.evaluate_many(Hs, True)
    for H, (T, dT) in zip(Hs, got, strict=True):
        exact = np.concatenate([g.table(fgn_acvf(H, np.arange(g.n))) for g in poly], axis=-1)
        dexact = np.concatenate([g.table(fgn_acvf_dH(H, np.arange(g.n))) for g in poly], axis=-1)
        assert np.max(np.abs(T - exact)) <= 1e-9 * np.max(np.abs(exact)), H
        assert np.max(np.abs(dT - dexact)) <= 1e-6 * np.max(np.abs(dexact)), H
