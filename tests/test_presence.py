"""The presence test of the source model stops its refits once their decision is settled, and
decides as the full refits do (the real floor of the pump scan, where the range's refit crawled 300
steps: issue 42)."""

from __future__ import annotations

import copy

import pytest

import tlsnoise.noise.sources.judgement as F  # where the fit calls the presence test
import tlsnoise.noise.sources.presence as P
import tlsnoise.noise.sources.spectral as S
from conftest import shared_file
from tlsnoise.extraction.roi import Region
from tlsnoise.extraction.target import PolarPrior
from tlsnoise.pipeline.analysis import analyze_file, source_fit
from tlsnoise.units import ARCSEC


@pytest.mark.slow
def test_the_presence_test_decides_as_the_full_refit_with_fewer_steps(monkeypatch):
    got = {}
    real = F.presence_test

    def keep(model, opt, free, params):
        got.update(model=model, opt=opt, free=free, params=copy.deepcopy(params))
        return real(model, opt, free, params)

    region = Region(cols=(0, 128), box=((-10, 10), (-10, 10), (-1.95, -1.75)))
    prior = PolarPrior(1e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC)
    res = analyze_file(shared_file("pumpAVisualReferenceImage.e57"), region=region, prior=prior)
    monkeypatch.setattr(F, "presence_test", keep)
    source_fit([res.plane], prior)  # in this process (analyze runs it beside the per-line work)
    model, opt, free, params = got["model"], got["opt"], got["free"], got["params"]
    # the range is tested (identified, relative SE > 0.1); phi is made to be tested too: the floor
    # does not identify it, so its refit settles below the threshold (the other branch)
    assert (
        params["r"]["identified"]["sigma"]
        and params["r"]["se"]["sigma"] > P.PRESENCE_SE * params["r"]["sigma"]
    )
    params["phi"] = {**params["phi"], "identified": {**params["phi"]["identified"], "sigma": True}}
    params["phi"]["se"] = {**params["phi"]["se"], "sigma": params["phi"]["sigma"]}
    calls = {"n": 0}
    evaluate = S.SpectralModel.evaluate

    def counted(self, *a, **k):
        calls["n"] += 1
        return evaluate(self, *a, **k)

    monkeypatch.setattr(S.SpectralModel, "evaluate", counted)
    early = P.presence_test(model, opt, free, params)
    n_early = calls["n"]
    monkeypatch.setattr(P, "_settled", lambda best: None)  # the refits run to convergence
    calls["n"] = 0
    full = P.presence_test(model, opt, free, params)
    n_full = calls["n"]
    assert early.keys() == full.keys()
    assert "r" not in early  # the range is present
    for s, lr in early.items():  # an absent source's ratio: the early one is an upper bound
        assert full[s] <= lr + 1e-9 and lr < P.LR_PRESENT
    assert "phi" in early  # not identified by a floor: absent, settled below the threshold
    assert n_early * 5 < n_full, (n_early, n_full)
