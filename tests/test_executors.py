"""The per-line analysis gives the same numbers serially, in local processes and on a Dask cluster."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from conftest import RTOL, max_difference, run_cli
from tlsnoise.errors import TlsnoiseError
from tlsnoise.pipeline.analysis import analyze_scan
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


@pytest.fixture(scope="module")
def scan():
    return simulate_panel(
        PanelScenario(preset="SH", width=0.25, height=0.35, outlier_radius=0.03, seed=8)
    ).scan


def test_processes_equal_serial(scan):
    a = analyze_scan(scan, f_laser=273438).to_dict()
    b = analyze_scan(scan, f_laser=273438, executor="processes", chunk_lines=37).to_dict()
    a["options"].pop("executor"), b["options"].pop("executor")
    assert max_difference(a, b) <= RTOL


def test_dask_local_cluster_equals_serial(scan, tmp_path):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster),
    ):
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        a = analyze_scan(scan, f_laser=273438).to_dict()
        b = analyze_scan(scan, f_laser=273438, executor="dask", scheduler=address, chunk_lines=40).to_dict()
        a["options"].pop("executor"), b["options"].pop("executor")
        assert max_difference(a, b) <= RTOL
        # and through the command line, against the same running cluster
        p = write_simulation(
            simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=9)), tmp_path / "s"
        )["ptx"]
        r1 = run_cli(
            "analyze", str(p), "--out", str(tmp_path / "serial"), "--quiet", "--no-report", "--preset", "SH"
        )
        r2 = run_cli(
            "analyze",
            str(p),
            "--out",
            str(tmp_path / "dask"),
            "--quiet",
            "--no-report",
            "--preset",
            "SH",
            "--executor",
            "dask",
            "--scheduler",
            address,
            "--chunk-lines",
            "30",
        )
        assert r1.returncode == 0 and r2.returncode == 0, r2.stderr
    d1 = json.loads((tmp_path / "serial" / "result.json").read_text())
    d2 = json.loads((tmp_path / "dask" / "result.json").read_text())
    assert d1["lines"] == d2["lines"] and d1["summary"] == d2["summary"]
    assert d2["options"]["executor"] == "dask"


def test_unknown_executor(scan):
    with pytest.raises(TlsnoiseError, match="executor must be one of"):
        analyze_scan(scan, executor="gpu-cloud", f_laser=273438)


def test_chunks_and_auto_executor(scan):
    from tlsnoise.pipeline.analysis import characterize_lines, line_chunks, resolve_executor

    lengths = np.array([300, 200, 500, 100, 900, 50])
    assert line_chunks(lengths, None, 600) == [(0, 2), (2, 4), (4, 5), (5, 6)]
    assert line_chunks(lengths, None, 10) == [(i, i + 1) for i in range(6)]  # a long series is a chunk
    assert line_chunks(lengths, 4, 1) == [(0, 4), (4, 6)]
    with pytest.raises(TlsnoiseError, match="chunk_lines"):
        line_chunks(lengths, 0, 1)
    assert resolve_executor("auto", 1000) == "serial"
    assert resolve_executor("dask", 1000) == "dask"
    # chunks by samples, serially: the same numbers as one batch, bit for bit
    series = analyze_scan(scan, f_laser=273438).series
    one = characterize_lines(series, 273438, "serial", chunk_samples=10**9)
    many = characterize_lines(series, 273438, "serial", chunk_samples=3000)
    for c in ("r", "phi", "lam"):
        for m in ("wn+fgn", "wn+powerlaw", "fgn"):
            for k, v in one.channels[c].models.fits[m].estimates.items():
                np.testing.assert_array_equal(
                    v, many.channels[c].models.fits[m].estimates[k], err_msg=f"{c} {m} {k}"
                )
        np.testing.assert_array_equal(one.channels[c].paper.R_fn_tot, many.channels[c].paper.R_fn_tot)
    np.testing.assert_array_equal(one.cross["phi,lam"].r_c, many.cross["phi,lam"].r_c)


def test_the_targets_planes_on_each_executor_give_the_same_numbers(tmp_path):
    """analyze_targets fits the targets' planes on the executor (analyze --scene's patches in
    parallel): serially, in local processes and on a Dask cluster the planes, the source model and
    the residual statistics agree to RTOL; an error in a target's plane still names the target."""
    from tlsnoise.extraction.roi import Region
    from tlsnoise.pipeline.analysis import TargetSpec, analyze_targets

    paths = []
    for i, kw in enumerate(({}, {"yaw": 1.2}, {"pitch": 1.0})):
        sc = PanelScenario(preset="SH", width=0.2, height=0.25, distance=6.0, seed=20 + i, **kw)
        sim = simulate_panel(sc)
        paths.append(str(write_simulation(sim, tmp_path / f"t{i}")["ptx"]))
    specs = [TargetSpec(p, None, 0, f"t{i}") for i, p in enumerate(paths)]
    docs = {}
    executors = ("serial", "processes") + (("dask",) if importlib.util.find_spec("distributed") else ())
    for ex in executors:
        res = analyze_targets(specs, f_laser=273438, executor=ex, min_length=32)
        docs[ex] = res.to_dict()
        docs[ex]["options"].pop("executor")
    for ex in executors[1:]:
        assert max_difference(docs["serial"], docs[ex]) <= RTOL, ex
    # a target whose region holds one line: its plane fails on a worker, and the error names it
    bad = [*specs[:2], TargetSpec(paths[2], Region(cols=(3, 4)), 0, "one line")]
    with pytest.raises(TlsnoiseError) as e:
        analyze_targets(bad, f_laser=273438, executor="processes", min_length=32)
    assert "one line" in e.value.message
