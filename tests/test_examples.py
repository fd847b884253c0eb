"""The scripts in examples/ run as a user runs them and print what they promise."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str) -> str:
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr and "Warning" not in res.stderr, res.stderr
    return res.stdout


def test_library_example(tmp_path):
    out = _run("library_scan.py", str(tmp_path / "lib"))
    m = re.search(r"r    sigma = ([\d.]+) \+- ([\d.]+) mm \(simulated 0.3\)", out)
    assert m, out
    sigma, se = float(m.group(1)), float(m.group(2))
    assert abs(sigma - 0.3) < 4 * se + 0.001  # printed to 3 digits
    assert "phi  not identified" in out and "lam  not identified" in out
    assert "covariance of one line: 900 x 900" in out
    assert (tmp_path / "lib" / "analysis" / "model.json").is_file()


def test_campaign_example(tmp_path):
    out = _run("campaign.py", str(tmp_path / "camp"), "--workers", "2")
    rows = [
        ln.split() for ln in out.splitlines() if ln.split()[:1] and ln.split()[0] in ("EH", "UH", "SH", "H")
    ]
    assert [r[0] for r in rows] == ["EH", "UH", "SH", "H"], out
    assert [float(r[1]) for r in rows] == [1093.8, 546.9, 273.4, 136.7]
    assert "fc(phi) =" in out and (tmp_path / "camp" / "campaign" / "campaign.html").is_file()
    # run again: every setting is reused
    again = _run("campaign.py", str(tmp_path / "camp"), "--workers", "2")
    assert again.count("(reused)") == 4, again
