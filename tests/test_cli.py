from __future__ import annotations

import json

import pytest

from conftest import expect_error, run_cli, shared_file


def test_info_json_on_real_e57():
    p = shared_file("pumpAVisualReferenceImage.e57")
    res = run_cli("info", str(p), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)["scans"][0]
    assert (info["n_cols"], info["n_rows"], info["n_valid"]) == (345, 1074, 155_201)


def test_simulate_then_info(tmp_path):
    res = run_cli(
        "simulate",
        "--out",
        str(tmp_path / "s"),
        "--preset",
        "H",
        "--seed",
        "3",
        "--outlier-radius",
        "0.05",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    truth = json.loads(res.stdout)
    assert (tmp_path / "s.ptx").is_file() and (tmp_path / "s.truth.json").is_file()
    assert truth["n_outliers"] > 0
    res = run_cli("info", str(tmp_path / "s.ptx"), "--json")
    info = json.loads(res.stdout)["scans"][0]
    assert info["likely_preset"] == "H"
    assert info["n_valid"] == truth["n_valid"]
    human = run_cli("info", str(tmp_path / "s.ptx"))
    assert "likely preset: H" in human.stdout


def test_demo(tmp_path):
    """The demo shows the product: three simulated panels (facing with the paper's overexposed
    disc, yawed, pitched) identify all three sources, each printed against its truth (within 3 SE
    here), the across-line verdict before them, the paper's residual statistics after."""
    res = run_cli("demo", "--out", str(tmp_path / "demo"))
    assert res.returncode == 0, res.stderr
    assert "tlsnoise demo" in res.stdout
    result = json.loads((tmp_path / "demo" / "result.json").read_text())
    assert result["scan"]["likely_preset"] == "SH"
    truths = result["truth"]["targets"]
    assert set(truths) == {"facing", "yawed", "pitched"}
    assert result["plane"]["n_outliers"] >= truths["facing"]["n_outliers"] * 0.95
    assert len(result["targets"]) == 3 and result["sources"]["n_targets"] == 3
    for c in ("r", "phi", "lam"):
        assert 0 < result["summary"][c]["R_fn_tot"]["mean"] < 100
    out = res.stdout
    assert out.index("across lines:") < out.index("noise of the observations") < out.index("paper R_FN/tot")
    noise = truths["facing"]["scenario"]["noise"]
    for c in ("r", "phi", "lam"):
        p = result["sources"]["sources"][c]
        assert all(p["identified"].values()), (c, p)
        for k in ("sigma", "R", "H"):
            assert abs(p[k] - noise[c][k]) <= 3 * p["se"][k], (c, k, p)
    assert "of the 9 identified estimates lie within 2 SE of the truth" in out
    assert len(out.splitlines()) <= 25


@pytest.mark.parametrize(
    ("content", "name", "needle"),
    [
        ("", "empty.ptx", "empty file"),
        ("3\n4\n0 0 0\n", "trunc.ptx", "line 4"),
        ("x y z\n", "bad.foo", "unknown file extension"),
        ("not an e57", "bad.e57", "not a readable E57"),
        ("not a las", "bad.las", "not a readable LAS"),
    ],
)
def test_error_cases(tmp_path, content, name, needle):
    p = tmp_path / name
    p.write_text(content)
    res = run_cli("info", str(p))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("tlsnoise: error: ") and str(p) in lines[0] and needle in lines[0]
    assert "Traceback" not in res.stderr
    debug = run_cli("--debug", "info", str(p))
    assert debug.returncode == 2 and "Traceback" in debug.stderr


def test_missing_file_and_bad_option(tmp_path):
    res = run_cli("info", str(tmp_path / "nope.ptx"))
    assert res.returncode == 2 and "no such file" in res.stderr
    res = run_cli("simulate", "--out", str(tmp_path / "x"), "--distance", "-3")
    assert res.returncode == 2 and "distance" in res.stderr
    assert not (tmp_path / "x.ptx").exists()
    res = run_cli("simulate")
    assert res.returncode == 2 and "--out" in res.stderr


def test_cli_conventions(tmp_path):
    """Examples in every --help, one naming scheme with the old names kept, deform's exit code 1
    when the target moved, adjust offering only the options it uses."""
    from tlsnoise.cli.commands import COMMANDS

    for name in COMMANDS:
        res = run_cli(name, "--help")
        assert res.returncode == 0 and "examples:" in res.stdout and f"tlsnoise {name}" in res.stdout, name
    assert "trend along the line" in " ".join(run_cli("analyze", "--help").stdout.split())  # --detrend
    a = run_cli(
        "simulate",
        "--out",
        str(tmp_path / "a"),
        "--preset",
        "H",
        "--width",
        "0.2",
        "--fn-share-range",
        "0.3",
        "--hurst",
        "0.9",
        "--json",
    )
    b = run_cli(
        "simulate",
        "--out",
        str(tmp_path / "b"),
        "--preset",
        "H",
        "--width",
        "0.2",
        "--R-range",
        "0.3",
        "--H",
        "0.9",
        "--json",
    )
    assert a.returncode == 0 and b.returncode == 0
    ta, tb = json.loads(a.stdout), json.loads(b.stdout)
    na, nb = ta["scenario"]["noise"], tb["scenario"]["noise"]
    assert na == nb and na["r"]["R"] == 0.3 and na["r"]["H"] == 0.9
    res = run_cli("adjust", str(tmp_path / "a.ptx"), "--model", "m.json", "--preset", "SH")
    assert res.returncode == 2 and "unrecognized arguments: --preset" in res.stderr
    # deform: exit 1 when the fully populated VCM says the target moved (5 mm), JSON still printed
    for i, dist in ((1, "5.0"), (2, "5.005")):
        r = run_cli(
            "simulate",
            "--out",
            str(tmp_path / f"e{i}"),
            "--preset",
            "H",
            "--width",
            "0.3",
            "--height",
            "0.3",
            "--distance",
            dist,
            "--seed",
            str(i),
        )
        assert r.returncode == 0, r.stderr
    res = run_cli(
        "deform",
        str(tmp_path / "e1.ptx"),
        str(tmp_path / "e2.ptx"),
        "--preset",
        "H",
        "--min-length",
        "64",
        "--json",
    )
    assert res.returncode == 1, res.stderr
    assert json.loads(res.stdout)["full"]["reject"] is True


def test_progress_bars_on_a_terminal_only(tmp_path):
    """tqdm bars when stderr is a terminal (a pseudo-terminal from util-linux ``script``), none with
    --quiet or in a pipe (the other CLI tests check that stderr stays empty or one line there)."""
    import shutil
    import subprocess

    from conftest import tlsnoise_exe

    if shutil.which("script") is None:
        pytest.skip("util-linux 'script' is needed to run the CLI on a pseudo-terminal")
    exe = tlsnoise_exe()[0]
    sim = run_cli(
        "simulate", "--out", str(tmp_path / "s"), "--preset", "H", "--width", "0.3", "--height", "0.3"
    )
    assert sim.returncode == 0, sim.stderr

    def on_tty(*args: str) -> str:
        cmd = " ".join([exe, *args])
        res = subprocess.run(
            ["script", "-qec", f"stty cols 120 rows 40; {cmd}", "/dev/null"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        return res.stdout.replace("\r", "\n")

    analyze = ["analyze", str(tmp_path / "s.ptx"), "--preset", "H", "--min-length", "64", "--no-report"]
    shown = on_tty(*analyze, "--out", str(tmp_path / "o"))
    assert "tlsnoise noise" in shown and "chunks" in shown and "tlsnoise plane" in shown
    quiet = on_tty(*analyze, "--out", str(tmp_path / "o"), "--quiet")
    assert "tlsnoise noise" not in quiet and "residual series" in quiet
    piped = run_cli(
        "analyze",
        str(tmp_path / "s.ptx"),
        "--out",
        str(tmp_path / "o2"),
        "--preset",
        "H",
        "--min-length",
        "64",
        "--no-report",
    )
    assert piped.returncode == 0 and piped.stderr == ""


def test_demo_refuses_a_folder_with_foreign_outputs(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "result.json").write_text("an earlier analysis of mine")
    res = run_cli("demo", "--out", str(d))
    expect_error(res, "--force", "result.json")
    assert (d / "result.json").read_text() == "an earlier analysis of mine"
    assert not (d / "scan").exists()


def test_a_mistyped_option_or_choice_gets_a_did_you_mean(tmp_path):
    from conftest import run_cli

    for args, hint in (
        (["analyze", "s.ptx", "--out", "o", "--preest", "SH"], "did you mean --preset for --preest?"),
        (["analyze", "s.ptx", "--out=o", "--min-lenght=64"], "did you mean --min-length for --min-lenght?"),
        (["analyse", "s.ptx"], "did you mean 'analyze'?"),
        (["analyze", "s.ptx", "--out", "o", "--gaps", "kep"], "did you mean 'keep'?"),
    ):
        r = run_cli(*args, cwd=tmp_path)
        assert r.returncode == 2 and hint in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = run_cli("analyze", "s.ptx", "--out", "o", "--zzzzzz", cwd=tmp_path)  # nothing close: no guess
    assert r.returncode == 2 and "did you mean" not in r.stderr
