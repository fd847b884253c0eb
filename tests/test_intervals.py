"""Profile-likelihood intervals of the source model (tlsnoise.noise.sources.intervals)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

from tlsnoise.extraction.target import extract_plane
from tlsnoise.noise.sources import fit as F
from tlsnoise.noise.sources import fit_sources, plane_source_data
from tlsnoise.noise.sources.data import normalise_intensity, thin
from tlsnoise.noise.sources.intervals import (
    METHOD,
    ROOT_TOL,
    profile_end,
    profile_fit,
    profile_intervals,
    to_coords,
)
from tlsnoise.noise.sources.params import IDX, NAMES, SYSTEMATIC_SE, with_values
from tlsnoise.noise.sources.spectral import fisher_scoring
from tlsnoise.simulation import PanelScenario, simulate_panel

TWO_PI = 2.0 * math.pi


class WhiteSpectrum:
    """The Whittle likelihood of ``m`` periodogram ordinates of white noise of variance ``a_r + c_r``
    (``E = (a_r + c_r) / 2 pi``): the interface of SpectralModel the profile uses."""

    _range_free: tuple[str, ...] = ()

    def __init__(self, I: np.ndarray) -> None:
        self.I = I

    def evaluate(self, theta, deriv=True):
        E = np.full(self.I.size, (theta[IDX["a_r"]] + theta[IDX["c_r"]]) / TWO_PI)
        D = np.zeros((self.I.size, len(NAMES)))
        D[:, [IDX["a_r"], IDX["c_r"]]] = 1.0 / TWO_PI
        return E, (D if deriv else None)

    def neg2loglik(self, E):
        return float(2.0 * np.sum(np.log(E) + self.I / E))

    def score(self, E, D):
        return D.T @ ((self.I - E) / (E * E))

    def information(self, E, D):
        Z = D / E[:, None]
        return Z.T @ Z

    def extra(self, theta, E, D=None):
        return 0.0, None, None


def _white_case(m: int, sigma: float, seed: int):
    rng = np.random.default_rng(seed)
    I = sigma**2 / TWO_PI * rng.exponential(size=m)  # periodogram of white noise: chi-square(2) / 2
    model = WhiteSpectrum(I)
    v_hat = TWO_PI * I.mean()  # the maximum-likelihood variance
    theta = np.zeros(len(NAMES))
    theta[IDX["a_r"]], theta[IDX["H_r"]] = v_hat, 0.5
    free = np.zeros(len(NAMES), bool)
    free[[IDX["a_r"], IDX["c_r"]]] = True  # R free: the profile holds sigma, not a
    L_hat = model.neg2loglik(model.evaluate(theta, False)[0])
    return model, theta, free, v_hat, L_hat


@pytest.mark.parametrize("m", [40, 2000])
def test_profile_of_white_noise_is_the_exact_likelihood_ratio_and_chi_square_interval(m):
    model, theta, free, v_hat, L_hat = _white_case(m, 0.3e-3, seed=m)
    q = 1.959964
    s_hat = math.sqrt(v_hat)
    se = s_hat / (2.0 * math.sqrt(m))  # SE of sigma from m exponential ordinates (delta method)
    ends = [
        profile_end(
            model, theta, L_hat, free, "r", "sigma", s_hat * math.exp(side * q * se / s_hat), side, q
        )[0]
        for side in (-1, 1)
    ]
    # the likelihood-ratio interval in closed form: D(v) = 2 m (v_hat / v - 1 - log(v_hat / v))
    D = lambda s: 2 * m * (v_hat / s**2 - 1 - math.log(v_hat / s**2)) - q * q  # noqa: E731
    exact = [brentq(D, 0.2 * s_hat, s_hat), brentq(D, s_hat, 5 * s_hat)]
    # the secant stops within ROOT_TOL of the root of sqrt(D): an end within that many SEs
    tol = 1.5 * ROOT_TOL * se
    assert ends == pytest.approx(exact, abs=tol)
    # and, the periodogram's sum being chi-square(2 m), the pivotal interval within O(1/m)
    piv = [math.sqrt(2 * m * v_hat / chi2.ppf(p, 2 * m)) for p in (0.975, 0.025)]
    assert ends == pytest.approx(piv, abs=tol + 2.0 * se / math.sqrt(m))
    # the interval is not the Wald one: for m = 40 the skew moves both ends by more than the tolerance
    if m == 40:
        wald = [s_hat - q * se, s_hat + q * se]
        assert abs(ends[1] - wald[1]) > 5 * tol and abs(ends[0] - wald[0]) > 5 * tol


@pytest.fixture(scope="module")
def skewed():
    """Seed 2 of the default panel at 10 m (lines independent): its optimum sits on the flat side of
    the sigma-H ridge, the Wald interval of sigma misses the truth (docs/validation_intervals.md)."""
    sc = PanelScenario(distance=10.0, seed=2)
    data = plane_source_data(extract_plane(simulate_panel(sc).scan))
    return sc, data


def test_profile_interval_is_wider_where_the_likelihood_is_skewed_and_names_its_method(skewed):
    sc, data = skewed
    fit = fit_sources(data, samples_per_line=sc.resolved_f_laser() / sc.mirror_rev_per_s)
    p = fit.params["r"]
    assert p["ci95_method"] == METHOD and "profile likelihood" in p["ci95_method"]
    wald, prof = p["ci95_wald"], p["ci95"]
    assert set(prof) == set(wald) == {"sigma", "R", "H"}
    se = p["se"]
    for k in prof:
        assert prof[k][0] < p[k] < prof[k][1]
        if k != "H":  # towards the truth (high sigma and R) the profile reaches beyond Wald's end
            assert prof[k][1] - wald[k][1] > 0.5 * se[k]
        assert prof[k][1] - prof[k][0] >= wald[k][1] - wald[k][0]
    truth = sc.noise["r"].sigma
    assert not wald["sigma"][0] <= truth <= wald["sigma"][1]
    assert prof["sigma"][0] <= truth <= prof["sigma"][1]


def test_profile_scoring_with_h_held_is_fisher_scoring_with_h_fixed(skewed):
    """The profile's coordinates (v, R) and its chain rule reach the optimum that the fit's own
    scoring reaches with H held by the free mask."""
    sc, data = skewed
    d = normalise_intensity(thin(data, F.MAX_POINTS))
    with threadpool_limits(1):
        lik = F.build_likelihood(d, F.DEFAULT_PRIOR, "auto", sc.resolved_f_laser() / sc.mirror_rev_per_s)
        ch = F.fit_range_models(lik, F.DEFAULT_PRIOR, F.range_candidates(d, "auto"), "bic")
        st = F.judge_at_optimum(lik.model, ch, F.DEFAULT_PRIOR, True)
        fr = st.free.copy()
        fr[IDX["H_r"]] = False
        ref = fisher_scoring(lik.model, with_values(st.opt.theta, H_r=0.95), fr, tol=1e-6, stall_after=10**6)
        u = to_coords(st.opt.theta, "r")
        u[IDX["H_r"]] = 0.95
        got = profile_fit(lik.model, u, st.free, "r", IDX["H_r"])
    dev = ref.neg2loglik - st.opt.neg2loglik
    assert dev > 1.0  # H = 0.95 is well off this seed's optimum: the check is not at the optimum
    assert got.neg2loglik == pytest.approx(ref.neg2loglik, abs=0.01)


def test_each_profile_end_is_where_the_scaled_deviance_reaches_the_quantile(skewed):
    """At both ends of sigma's and R's profile interval (seed 2) the profile's deviance, scaled by
    min(1, se_model^2 / se_robust^2), is q^2 to the root's tolerance; H's ends hold its systematic
    SE too, and without it are such ends as well."""
    sc, data = skewed
    d = normalise_intensity(thin(data, F.MAX_POINTS))
    with threadpool_limits(1):
        lik = F.build_likelihood(d, F.DEFAULT_PRIOR, "auto", sc.resolved_f_laser() / sc.mirror_rev_per_s)
        ch = F.fit_range_models(lik, F.DEFAULT_PRIOR, F.range_candidates(d, "auto"), "bic")
        st = F.judge_at_optimum(lik.model, ch, F.DEFAULT_PRIOR, True)
        params = copy.deepcopy(st.params)
        q = st.cov.quantile
        profile_intervals(lik.model, st.opt.theta, st.opt.neg2loglik, st.free, params, q)
        p = params["r"]
        for name, held in (("sigma", "a_r"), ("R", "c_r"), ("H", "H_r")):
            se_stat = math.sqrt(p["se"][name] ** 2 - SYSTEMATIC_SE.get(name, 0.0) ** 2)
            scale = min(1.0, (p["se_model"][name] / se_stat) ** 2)
            for side, end in zip((-1, 1), p["ci95"][name], strict=True):
                if name == "H":  # the systematic part out again
                    end = p["H"] + side * math.sqrt((end - p["H"]) ** 2 - (q * SYSTEMATIC_SE["H"]) ** 2)
                u = to_coords(st.opt.theta, "r")
                u[IDX[held]] = end**2 if name == "sigma" else end
                prof = profile_fit(lik.model, u, st.free, "r", IDX[held])
                r = math.sqrt(scale * max(prof.neg2loglik - st.opt.neg2loglik, 0.0))
                assert r == pytest.approx(q, abs=2 * ROOT_TOL), (name, side)
