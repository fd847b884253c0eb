"""Missing samples kept as gaps inside the series against splitting the lines at them.

    python validation/gaps.py [--reps 8] [--scans 5] [--out docs/validation_gaps.md]

Lines of 311 samples (the demo's length; 200 lines, about 62,000 samples per replication) of white
noise + fGn with R = 0.5 and H = 0.95 or 0.8, a share q of the samples missing, each on its own at
random.  Per replication and q:

- ``complete``: the debiased pooled fit (:func:`tlsnoise.noise.estimators.fit_pooled`) of the lines
  before any sample was removed;
- ``keep``: the same fit of the lines with their gaps (NaN; :mod:`tlsnoise.noise.missing`), what
  ``--gaps keep`` (the default) analyses;
- ``split``: the lines cut at every missing sample, runs of at least 128 samples kept
  (``--gaps split``, the policy before);
- the per-line joint fits of the gapped lines (:func:`tlsnoise.noise.estimators.fit_wn_fgn`), their
  mean R after the bias correction at the pooled model with the lines' gaps
  (:func:`tlsnoise.noise.bias.line_bias`, ``missing``).

+- is the standard error of the mean over the replications.  A second table: the share of lines the
adequacy tests reject at 5 % when the model holds, with and without gaps.  A third: whole analyses
of simulated scans with 2 % of their points lost, the source model of the range.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.extraction.residuals import detrend
from tlsnoise.noise.bias import line_bias
from tlsnoise.noise.estimators import fit_pooled, fit_wn_fgn
from tlsnoise.simulation import mixed_noise

N, LINES, MIN_RUN = 311, 200, 128


def runs(x: np.ndarray, miss: np.ndarray) -> list[np.ndarray]:
    """The contiguous runs of at least MIN_RUN samples of every line, centred (the split policy)."""
    out = []
    for a, m in zip(x, miss, strict=True):
        cut = np.flatnonzero(m)
        for s, e in zip(np.r_[0, cut + 1], np.r_[cut, a.size], strict=True):
            if e - s >= MIN_RUN:
                out.append(a[s:e] - a[s:e].mean())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--scans", type=int, default=5, help="simulated scans of the whole-analysis table")
    ap.add_argument("--out")
    a = ap.parse_args()
    rng = np.random.default_rng(11)
    t0 = time.perf_counter()
    rows = [
        "| true H | missing | R complete | R keep | R keep - complete | R split | H complete | H keep | "
        "H split | split: series, median length | lines (keep): mean R corrected |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    k = np.sqrt(a.reps)

    def cell(v: list[float]) -> str:
        bad = int(np.sum(~np.isfinite(v)))
        if bad:
            return f"no run of {MIN_RUN} in {bad} of {len(v)}"
        return f"{np.mean(v):+.3f} +- {np.std(v, ddof=1) / k:.3f}".lstrip("+")

    for H0 in (0.95, 0.8):
        for q in (0.005, 0.02, 0.05):
            res: dict[str, list[float]] = {
                key: [] for key in ("Rc", "Rk", "Rs", "dR", "Hc", "Hk", "Hs", "ns", "ls", "lines")
            }
            for _ in range(a.reps):
                x = mixed_noise(1.0, 0.5, N, LINES, rng, H=H0)
                miss = rng.random(x.shape) < q
                xk = detrend(np.where(miss, np.nan, x))
                full = fit_pooled(list(detrend(x)), debiased=True)
                keep = fit_pooled(list(xk), debiased=True)
                segs = runs(x, miss)
                split = fit_pooled(segs, debiased=True) if segs else None  # no run long enough
                for tag, f in (("c", full), ("k", keep), ("s", split)):
                    res["R" + tag].append(float(f["R_model"][0]) if f is not None else np.nan)
                    res["H" + tag].append(float(f["H"][0]) if f is not None else np.nan)
                res["dR"].append(res["Rk"][-1] - res["Rc"][-1])
                res["ns"].append(len(segs))
                res["ls"].append(float(np.median([s.size for s in segs])) if segs else 0.0)
                lines = fit_wn_fgn(xk)
                n_miss = miss.sum(axis=1)
                lengths = np.full(LINES, N)
                b = line_bias(
                    keep["sigma2_wn"][0], keep["sigma2_fn"][0], keep["H"][0], lengths, missing=n_miss
                )
                res["lines"].append(float(np.nanmean(b.correct(lengths, lines["R_model"]))))
            rows.append(
                f"| {H0} | {100 * q:.1f} % | {cell(res['Rc'])} | {cell(res['Rk'])} | {cell(res['dR'])} | "
                f"{cell(res['Rs'])} | "
                f"{cell(res['Hc'])} | {cell(res['Hk'])} | {cell(res['Hs'])} | "
                f"{np.mean(res['ns']):.0f}, {np.mean(res['ls']):.0f} | {cell(res['lines'])} |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"Produced by `python validation/gaps.py --reps {a.reps} --scans {a.scans}` "
            f"(tlsnoise {__version__}, Python "
            f"{platform.python_version()}, {platform.machine()}, {time.perf_counter() - t0:.0f} s); seeded.",
            "",
            f"{LINES} lines of {N} samples per replication, R = 0.5; a share of the samples missing, each",
            "on its own at random. `complete`: the lines before the samples were removed; `keep`: with",
            "their gaps (`--gaps keep`, the default); `split`: cut at every gap, runs of at least",
            f"{MIN_RUN} samples (`--gaps split`). R and H of the debiased pooled fit (`keep - complete`:",
            "the paired difference on the same noise); the last column is the mean per-line R of the",
            "gapped lines after the bias correction. +- is the standard error of the mean over the",
            "replications.",
            "",
            *rows,
        ]
    )
    if a.out:
        write_section(a.out, "# Validation of the gap handling", "## Missing samples inside a line", body)
    print(body)
    title = "# Validation of the gap handling"
    adequacy = adequacy_table(np.random.default_rng(3))
    if a.out:
        write_section(a.out, title, "## Adequacy tests on lines with gaps", adequacy)
    print(adequacy)
    centring = centring_table()
    if a.out:
        write_section(a.out, title, "## The centring term of the expected periodogram", centring)
    print(centring)
    lines = per_line_table(np.random.default_rng(9))
    if a.out:
        write_section(a.out, title, "## Per-line fits: the first-order form against the exact one", lines)
    print(lines)
    scans = scan_table(a.scans)
    if a.out:
        write_section(a.out, title, "## Scans with drop-outs, the whole analysis", scans)
    print(scans)
    return 0


def centring_table() -> str:
    """How far the expectation without the centring on the observed mean (the mask autocorrelation
    alone, Sykulski et al. 2019, Sec. 5) lies from the exact one, for fGn + white noise (variance
    0.7 of it white, as in tests/test_missing.py)."""
    from tlsnoise.noise.acvf import fgn_acvf
    from tlsnoise.noise.missing import mask_autocorrelation, mask_group, masked_expected_periodogram
    from tlsnoise.noise.spectra import expected_periodogram

    rows = [
        "| n | missing samples | H | largest relative difference | at frequency k |",
        "|---|---|---|---|---|",
    ]
    for n, missing, H in ((47, [3], 0.95), (40, [3, 17, 18, 30], 0.9), (311, [40, 150, 151, 260], 0.95)):
        g = np.ones(n)
        g[missing] = 0
        c = np.ravel(fgn_acvf(H, np.arange(n)))
        c[0] += 0.7 if n == 47 else 0.0
        exact = masked_expected_periodogram(mask_group(g[None]), c[None])[0]
        rel = np.abs(expected_periodogram(c, taper=mask_autocorrelation(g)) / exact - 1)
        rows.append(f"| {n} | {missing} | {H} | {100 * rel.max():.1f} % | {int(np.argmax(rel)) + 1} |")
    return "\n".join(
        [
            "The expected periodogram of a gapped series with the mask autocorrelation alone, against the",
            "exact one with the centring on the observed mean (`tlsnoise.noise.missing`); fGn (n = 47:",
            "plus white noise of variance 0.7).",
            "",
            *rows,
        ]
    )


def per_line_table(rng: np.random.Generator, lines: int = 600) -> str:
    """The standard per-line joint fit of gapped lines with the first-order form of their expected
    periodogram (``leak``, the default) against the exact form (``acf``): the rms of the per-line
    differences against the lines' median standard error, the means, and the fits' times."""
    from tlsnoise.noise.estimators._common import run_spectra
    from tlsnoise.noise.estimators.optimiser import fit_coloured
    from tlsnoise.noise.estimators.shapes import fgn_shape

    rows = [
        "| n | missing | quantity | mean complete | mean first-order | mean exact | rms first-order - exact "
        "| median SE of a line | time first-order / exact [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for n, q in ((184, 0.025), (311, 0.01), (311, 0.03), (1000, 0.01)):
        x = detrend(mixed_noise(1.0, 0.5, n, lines, rng, H=0.95))
        xm = detrend(np.where(rng.random(x.shape) < q, np.nan, x))
        fits, secs = {}, {}
        for mode in ("leak", "acf"):
            shape = fgn_shape((0.5, 0.99), gaps=mode)
            t = time.perf_counter()
            fits[mode] = run_spectra(xm, lambda S, shape=shape: fit_coloured(S, shape, mixture=True))
            secs[mode] = time.perf_counter() - t
        full = fit_wn_fgn(x)
        for k in ("R_model", "H"):
            d = fits["leak"][k] - fits["acf"][k]
            rows.append(
                f"| {n} | {100 * q:.1f} % | {k} | {np.nanmean(full[k]):.3f} | "
                f"{np.nanmean(fits['leak'][k]):.3f} | "
                f"{np.nanmean(fits['acf'][k]):.3f} | {np.sqrt(np.nanmean(d * d)):.3f} | "
                f"{np.nanmedian(fits['acf'].se[k]):.2f} | {secs['leak']:.2f} / {secs['acf']:.2f} |"
            )
    return "\n".join(
        [
            f"{lines} lines of white noise + fGn (R = 0.5, H = 0.95) per row, a share of their samples",
            "removed at random; the standard (not debiased) per-line joint fit with the first-order form",
            "of a gapped line's expected periodogram (the default) and with the exact form. `mean",
            "complete`: the same lines before the samples were removed. The per-line mean is",
            "bias-corrected afterwards by simulating the same estimator on lines with gaps",
            "(`tlsnoise.noise.bias`).",
            "",
            *rows,
        ]
    )


def scan_table(n_scans: int, q: float = 0.02) -> str:
    """Simulated 50 x 50 cm facing panels at 5 m (SH; range noise 0.3 mm, R 0.5, H 0.95; white angle
    noise 2"), each analysed as scanned, with a share ``q`` of its points lost at random kept as gaps
    (``--gaps keep``) and cut at them (``--gaps split``): the source model of the range."""
    import dataclasses

    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
    from tlsnoise.units import ARCSEC

    angle = ChannelNoise(2 * ARCSEC)
    noise = {"r": ChannelNoise(0.3e-3, 0.5, 0.95), "phi": angle, "lam": angle}
    out: dict[str, dict[str, list[float]]] = {}
    for i in range(n_scans):
        scan = simulate_panel(
            PanelScenario(preset="SH", width=0.5, height=0.5, noise=noise, seed=21 + i)
        ).scan
        drop = np.random.default_rng(100 + i).random(scan.valid.shape) < q
        gapped = dataclasses.replace(scan, valid=scan.valid & ~drop)
        for name, s, g in (
            ("as scanned", scan, "keep"),
            ("keep", gapped, "keep"),
            ("split", gapped, "split"),
        ):
            r = analyze_scan(s, gaps=g)
            p = r.sources.params["r"]
            d = out.setdefault(name, {k: [] for k in ("sigma", "R", "H", "bound", "series", "len")})
            d["sigma"].append(1e3 * p["sigma"])
            d["R"].append(p["R"])
            d["H"].append(p["H"])
            d["bound"].append(float(p["origin"]["H"] == "bound"))
            d["series"].append(len(r.series.segments))
            d["len"].append(float(r.series.summary()["length_median"]))
    k = np.sqrt(n_scans)

    def cell(v: list[float], f: str = ".3f") -> str:
        return f"{np.mean(v):{f}} +- {np.std(v, ddof=1) / k:{f}}"

    rows = [
        "| data | range sigma [mm] | R | H | H held at the bound | series, median length |",
        "|---|---|---|---|---|---|",
    ]
    for name, d in out.items():
        rows.append(
            f"| {name} | {cell(d['sigma'], '.4f')} | {cell(d['R'])} | {cell(d['H'])} | "
            f"{int(sum(d['bound']))} of {n_scans} | {np.mean(d['series']):.0f}, {np.mean(d['len']):.0f} |"
        )
    return "\n".join(
        [
            f"{n_scans} simulated 50 x 50 cm panels facing the scanner at 5 m (preset SH; range noise",
            '0.3 mm, R = 0.5, H = 0.95; white angle noise 2"), each analysed as scanned and with '
            f"{100 * q:.0f} % of its points lost",
            "at random (`--gaps keep` and `--gaps split`); the source model of the range (truth 0.3 mm,",
            "0.5, 0.95). +- is the standard error of the mean over the scans.",
            "",
            *rows,
        ]
    )


def adequacy_table(rng: np.random.Generator, lines: int = 800, H: float = 0.9) -> str:
    """The share of lines the adequacy tests reject at 5 % when the model holds, with and without
    gaps: the standardised periodogram ``I / E I`` of a gapped line has slightly correlated ordinates,
    so the tests' null distributions hold only approximately there."""
    x = mixed_noise(1.0, 0.5, N, lines, rng, H=H)
    rows = [
        "| missing | Milhoj's test rejects | low-band test rejects |",
        "|---|---|---|",
    ]
    for q in (0.0, 0.02, 0.05):
        xm = np.where(rng.random(x.shape) < q, np.nan, x) if q else x
        f = fit_wn_fgn(detrend(xm))
        rows.append(
            f"| {100 * q:.0f} % | {100 * np.nanmean(f['gof_p'] < 0.05):.1f} % | "
            f"{100 * np.nanmean(f['gof_low_p'] < 0.05):.1f} % |"
        )
    se = 100 * np.sqrt(0.05 * 0.95 / lines)
    return "\n".join(
        [
            f"{lines} lines of {N} samples of white noise + fGn (R = 0.5, H = {H}), the same noise with a",
            "share of its samples removed at random; the per-line joint fit and its adequacy tests",
            f"(`tlsnoise.noise.adequacy`) at 5 % (binomial SE of a 5 % rate: {se:.1f} %).",
            "",
            *rows,
        ]
    )


if __name__ == "__main__":
    sys.exit(main())
