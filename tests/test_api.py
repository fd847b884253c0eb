"""The Python API: ``tlsnoise.analyze`` returns typed results; one frozen options object, checked
before any file is read, whose ``to_dict`` is what ``result.json`` records; the numpydoc Examples of
the public functions run as doctests."""

from __future__ import annotations

import doctest
import importlib
import json

import pytest

import tlsnoise
from tlsnoise.errors import TlsnoiseError
from tlsnoise.pipeline.options import RUN_RECORD, AnalysisOptions
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("api")
    return write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.3, height=0.3, seed=4)), tmp / "p"
    )


def test_analyze_returns_typed_sources_and_a_model(panel, tmp_path):
    from tlsnoise.model.stochastic import StochasticModel
    from tlsnoise.noise.sources import SourceEstimate

    res = tlsnoise.analyze(panel["ptx"], preset="SH", min_length=64)
    r = res.sources["r"]
    assert isinstance(r, SourceEstimate) and r.identified["sigma"]
    assert abs(r.sigma - 0.3e-3) < 4 * r.se["sigma"]  # simulated 0.3 mm
    assert not res.sources["phi"].identified["sigma"]  # one facing panel: the angles are not seen
    assert "not identified" in res.sources["phi"].verdict()
    m = res.model
    assert isinstance(m, StochasticModel) and m.channels["r"].sigma == pytest.approx(r.sigma, rel=1e-12)
    paths = res.save(tmp_path / "out", figures=False)
    doc = json.loads(paths["result"].read_text())
    assert doc["sources"]["sources"]["r"]["sigma"] == pytest.approx(r.sigma, rel=1e-12)
    assert json.loads(paths["model"].read_text())["schema"].startswith("tlsnoise.model/")


def test_result_records_the_options_and_reads_them_back(panel):
    opts = AnalysisOptions.from_cli_units({"sigma_range": 0.4, "min_length": 64, "preset": "SH", "seed": 3})
    doc = tlsnoise.analyze(panel["ptx"], options=opts).to_dict(per_line=False)
    recorded = doc["options"]
    assert {k: recorded[k] for k in opts.to_dict()} == json.loads(json.dumps(opts.to_dict()))
    assert set(recorded) - set(opts.to_dict()) <= RUN_RECORD
    assert AnalysisOptions.from_dict(recorded) == opts
    assert AnalysisOptions.from_dict(opts.to_dict()) == opts


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"min_lenght": 64}, "min_lenght"),
        ({"paper_method": "fast"}, "paper_method"),
        ({"min_length": 4}, "min_length"),
        ({"preset": "ZZ"}, "preset"),
        ({"preset": "SH", "f_laser": 1e5}, "preset"),
        ({"gaps": "fill"}, "gaps"),
    ],
)
def test_a_bad_option_fails_before_any_file_is_read(overrides, field, tmp_path):
    """The scan does not exist: the error is about the option, so it came before any reading."""
    with pytest.raises(TlsnoiseError) as exc:
        tlsnoise.analyze(tmp_path / "missing.ptx", **overrides)
    assert exc.value.field == field or field in str(exc.value), str(exc.value)
    assert "missing.ptx" not in str(exc.value)


def test_from_dict_refuses_what_it_does_not_know():
    with pytest.raises(TlsnoiseError, match="unknown option") as exc:
        AnalysisOptions.from_dict({"min_lenght": 64})
    assert exc.value.field == "min_lenght"
    with pytest.raises(TlsnoiseError, match="range_a_m") as exc:
        AnalysisOptions.from_dict({"prior": {"range_a_m": 1e-4}})
    assert exc.value.field == "prior"


def test_options_from_toml(tmp_path):
    p = tmp_path / "opts.toml"
    p.write_text('sigma_range = 0.5\nsigma-angle = 3.0\nmin-length = 64\npreset = "SH"\n')
    o = AnalysisOptions.from_toml(p)
    assert o.prior.range_a == pytest.approx(0.5e-3) and o.prior.lam == pytest.approx(3.0 / 206264.80625)
    assert o.min_length == 64 and o.preset == "SH"
    assert o == AnalysisOptions.from_cli_units(
        {"sigma_range": 0.5, "sigma_angle": 3.0, "min_length": 64, "preset": "SH"}
    )
    p.write_text("min_length = 2\n")
    with pytest.raises(TlsnoiseError) as exc:
        AnalysisOptions.from_toml(p)
    assert exc.value.field == "min_length" and str(p) in str(exc.value)


# the modules whose public functions carry numpydoc Examples
DOCTEST_MODULES = [
    "tlsnoise.pipeline.api",
    "tlsnoise.noise.sources.view",
    "tlsnoise.pipeline.options",
    "tlsnoise.simulation.plan",
    "tlsnoise.model.stochastic",
    "tlsnoise.extraction.timing",
    "tlsnoise.extraction.target",
]


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_examples_run_as_doctests(name):
    mod = importlib.import_module(name)
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in finder.find(mod, name) if t.examples]
    assert tests, f"{name} has no Examples"
    for t in tests:
        runner.run(t)
    res = runner.summarize(verbose=False)
    assert res.failed == 0 and res.attempted > 0


def test_the_command_line_and_the_campaign_default_to_the_options_object():
    """``analyze`` with no option and a campaign with no ``[options]`` give ``AnalysisOptions()``."""
    from tlsnoise.cli.main import build_parser
    from tlsnoise.cli.options import analysis_kwargs
    from tlsnoise.pipeline.campaign import DEFAULTS

    args = build_parser().parse_args(["analyze", "scan.ptx", "--out", "o"])
    assert analysis_kwargs(args)["options_record"] == AnalysisOptions().to_dict()
    campaign = {k: v for k, v in DEFAULTS.items() if k not in ("report", "auto_threshold")}
    assert AnalysisOptions.from_cli_units(campaign) == AnalysisOptions()
