"""Writing the outputs of ``analyze``: ``result.json``, ``model.json``, ``lines.csv``, ``figures/`` and
``report.html``, all together (:class:`~tlsnoise.io.transaction.OutputFolder`: the files are staged in
a hidden sibling folder and swapped in as a whole).  An existing file in that namespace must be an
unchanged tlsnoise output unless ``force``; other files in the folder are kept.
"""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import CHANNELS
from ..io.atomic import atomic_write, dumps, read_json, strict, write_json
from ..io.transaction import OutputFolder
from ..model.schema import build_model

__all__ = [
    "ANALYZE_OUTPUTS",
    "REPORT_OUTPUTS",
    "SCENE_OUTPUTS",
    "lines_csv",
    "load_result",
    "output_folder",
    "write_lines_csv",
    "write_output_files",
    "write_outputs",
]

REPORT_OUTPUTS = ("report.html", "figures")
ANALYZE_OUTPUTS = ("result.json", "model.json", "lines.csv", *REPORT_OUTPUTS)
# analyze --scene writes its targets too; a run that does not write targets.toml leaves one alone (it
# may be the run's own --targets input, or the user's)
SCENE_OUTPUTS = (*ANALYZE_OUTPUTS, "targets.toml")


def output_folder(
    out: str | Path, force: bool = False, inputs: list[str | Path] = (), namespace=ANALYZE_OUTPUTS
) -> OutputFolder:
    """The transactional output folder of an analysis: checked now (before any work), staged on
    ``with``, swapped in when the block ends without an error.  ``inputs`` inside the folder are kept."""
    return OutputFolder(out, namespace, force=force, keep=inputs)


LINE_FIELDS = [
    "column",
    "segment",
    "row_start",
    "row_stop",
    "n",
    "n_missing",
    "channel",
    "R_fn_tot",
    "fc_cycles_per_sample",
    "fc_hz",
    "alpha_raw",
    "paper_flags",
    "R_joint",
    "R_joint_se",
    "R_model",
    "R_model_corrected",
    "H",
    "H_se",
    "sigma2_wn",
    "sigma2_fn",
    "joint_flags",
    "d_powerlaw",
    "R_powerlaw",
    "best_model",
    "r_c",
    "corr0",
    "milhoj_p",
    "low_band_p",
    "flicker_lr",
    "variance_unit",
]
# units of the columns (docs/guide.md, Files): R_* in %, fc_hz in Hz, fc_cycles_per_sample in cycles per
# sample, sigma2_* in variance_unit (m^2 for r, rad^2 for phi and lam), H, d, r_c, corr0, p-values 1


def _cells(values: Any) -> list[Any]:
    """CSV cells of an array: Python numbers (repr, as the JSON has them), NaN as an empty cell."""
    a = np.asarray(values)
    if a.dtype.kind == "f":
        return [None if v != v or v in (np.inf, -np.inf) else v for v in a.tolist()]
    return a.tolist()


def _flag_cells(flags: Any) -> list[str]:
    from ..noise.estimators.results import flag_names

    f = np.asarray(flags, np.int64)
    names = {int(u): ";".join(flag_names(int(u))) for u in np.unique(f)}
    return [names[v] for v in f.tolist()]


def _line_rows(result: Any, a: int, b: int) -> Iterator[tuple[Any, ...]]:
    """The ``lines.csv`` rows of series ``a .. b - 1``: the three channels of a line together."""
    segs = result.series.segments[a:b]
    noise = result.noise
    m = len(segs)
    common = [
        [s.column for s in segs],
        [s.segment for s in segs],
        [s.row_start for s in segs],
        [s.row_stop for s in segs],
        [s.n for s in segs],
        [s.n_missing for s in segs],
    ]
    cross = noise.cross.get("phi,lam")
    rc = _cells(cross.r_c[a:b]) if cross is not None else [None] * m
    c0 = _cells(cross.corr0[a:b]) if cross is not None else [None] * m
    per_channel = []
    for c in CHANNELS:
        ch = noise.channels[c]
        Rc = result.corrected_R(c)
        p, j, q = ch.paper, ch.models.fits["wn+fgn"], ch.models.fits["wn+powerlaw"]
        cols = [
            *common,
            [c] * m,
            _cells(p.R_fn_tot[a:b]),
            _cells(p.fc_cycles_per_sample[a:b]),
            _cells(p.fc_hz[a:b]),
            _cells(p.alpha_raw[a:b]),
            _flag_cells(p.flags[a:b]),
            _cells(100 * j["R"][a:b]),
            _cells(100 * j.se["R"][a:b]),
            _cells(100 * j["R_model"][a:b]),
            _cells(100 * Rc[a:b]) if Rc is not None else [None] * m,
            _cells(j["H"][a:b]),
            _cells(j.se["H"][a:b]),
            _cells(j["sigma2_wn"][a:b]),
            _cells(j["sigma2_fn"][a:b]),
            _flag_cells(j.flags[a:b]),
            _cells(q["d"][a:b]),
            _cells(100 * q["R"][a:b]),
            [str(v) for v in ch.models.best_bic[a:b].tolist()],
            rc,
            c0,
            _cells(j["gof_p"][a:b]),
            _cells(j["gof_low_p"][a:b]),
            _cells(2.0 * (ch.models.fits["wn"].neg_loglik[a:b] - j.neg_loglik[a:b])),
            ["m^2" if c == "r" else "rad^2"] * m,
        ]
        per_channel.append(zip(*cols, strict=True))
    return itertools.chain.from_iterable(zip(*per_channel, strict=True))


def write_lines_csv(result: Any, fh: IO[str], block: int = 5000) -> None:
    """Write ``lines.csv`` of an :class:`~tlsnoise.pipeline.analysis.AnalysisResult` to ``fh``: one row per
    line/segment and channel, built column by column from the estimators' arrays, ``block`` lines
    at a time (time linear and memory bounded in the number of lines)."""
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(LINE_FIELDS)
    m = len(result.series.segments)
    for a in range(0, m, block):
        w.writerows(_line_rows(result, a, min(m, a + block)))


def lines_csv(result: Any) -> str:
    """``lines.csv`` as a string (see :func:`write_lines_csv`)."""
    buf = io.StringIO()
    write_lines_csv(result, buf)
    return buf.getvalue()


INDENT_MAX_LINES = 2000  # result.json of more lines is written on one line (same content)
# above this many series result.json does not repeat the per-line records: they are in lines.csv
LINES_IN_RESULT_MAX = 5000


def write_outputs(
    result: Any,
    out: str | Path,
    source: str,
    command: list[str],
    figures: bool = True,
    force: bool = False,
    svg: bool = False,
) -> dict[str, Path]:
    """Write every output of an :class:`~tlsnoise.pipeline.analysis.AnalysisResult` into ``out``, as a whole
    (:func:`output_folder`); returns the final paths."""
    with output_folder(out, force, [source]) as folder:
        paths = write_output_files(result, folder.path, source, command, figures, svg=svg)
    return {k: folder.final(v) for k, v in paths.items()}


def write_output_files(
    result: Any,
    out: str | Path,
    source: str,
    command: list[str],
    figures: bool = True,
    svg: bool = False,
    extra: dict[str, Any] | None = None,
    extra_figures: dict[str, dict[str, str]] | None = None,
) -> dict[str, Path]:
    """Write the output files into the folder ``out`` (a staging folder of :func:`output_folder`):
    ``extra`` keys are added to ``result.json`` (the demo's truth); ``svg`` adds SVG figures;
    ``extra_figures`` are figures already drawn into ``out/figures`` (the scene's patches) that the
    report shows with its own."""
    from . import write_report
    from .figures import start_figures

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    many = len(result.series.segments) > LINES_IN_RESULT_MAX
    doc = result.to_dict(per_line=not many)
    if many:
        doc["lines_file"] = "lines.csv"
    doc["options"]["command"] = list(command)
    # the figures need neither the model nor the files: they are drawn (in worker processes where
    # there are several CPUs) while the model is fitted and the files are written
    # (JSON types only, NaN as null: what result.json holds and the report reads)
    doc = strict(doc)
    job = start_figures(doc, out / "figures", svg) if figures else None
    try:
        paths = _write_files(result, out, doc, source, command, extra)
        if job is not None:
            figs = {**(extra_figures or {}), **job.wait()}
            paths["report"] = write_report(doc, out, doc["model"], svg, figures=figs)
    finally:
        if job is not None:
            job.close()
    return paths


def _write_files(
    result: Any, out: Path, doc: dict[str, Any], source: str, command: list[str], extra: dict | None
) -> dict[str, Path]:
    """model.json, lines.csv and result.json of :func:`write_output_files`."""
    model = build_model(result, source, command)
    paths = {"result": out / "result.json", "model": out / "model.json", "lines": out / "lines.csv"}
    write_json(paths["model"], model)
    with atomic_write(paths["lines"], "w", encoding="utf-8", newline="") as fh:
        write_lines_csv(result, fh)
    doc["model"] = model = strict(model)
    doc.update(strict(extra or {}))
    # indented for reading, except for large scans, where the indenting encoder would dominate the run
    text = dumps(doc, 2 if len(result.series.segments) <= INDENT_MAX_LINES else None, clean=False)
    with atomic_write(paths["result"], "w", encoding="utf-8") as fh:
        fh.write(text + "\n")
    return paths


def load_result(path: str | Path) -> dict[str, Any]:
    """Read a ``result.json`` (or the folder holding one) and check its schema."""
    p = Path(path)
    if p.is_dir():
        p = p / "result.json"
    doc = read_json(p, "a result.json of tlsnoise analyze")
    if not isinstance(doc, dict) or doc.get("schema") != "tlsnoise.result/1":
        raise TlsnoiseError("expected schema 'tlsnoise.result/1'", path=p, field="schema")
    for key, kind in RESULT_FIELDS.items():
        if not isinstance(doc.get(key), kind):
            raise TlsnoiseError(
                f"missing or malformed (expected a JSON {'list' if kind is list else 'object'}); "
                "this result.json was not written by tlsnoise analyze, or was edited",
                path=p,
                field=key,
            )
    for c in ("r", "phi", "lam"):
        if not isinstance(doc["summary"].get(c), dict):
            raise TlsnoiseError("missing channel summary", path=p, field=f"summary.{c}")
    return doc


# top-level fields of result.json that the report and calibrate read
RESULT_FIELDS = {
    "scan": dict,
    "plane": dict,
    "identifiability": dict,
    "series": dict,
    "lines": list,
    "summary": dict,
    "plots": dict,
    "options": dict,
}
