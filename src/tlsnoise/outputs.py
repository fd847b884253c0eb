"""Writing the outputs of ``analyze``: ``result.json``, ``model.json``, ``lines.csv``, ``figures/`` and
``report.html``, all together (:class:`~tlsnoise.io.transaction.OutputFolder`: the files are staged in
a hidden sibling folder and swapped in as a whole).  An existing file in that namespace must be an
unchanged tlsnoise output unless ``force``; other files in the folder are kept.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np

from .errors import TlsnoiseError
from .io.atomic import atomic_write, read_json, write_json
from .io.transaction import OutputFolder
from .model import build_model
from .residuals import CHANNELS

__all__ = [
    "ANALYZE_OUTPUTS",
    "REPORT_OUTPUTS",
    "lines_csv",
    "load_result",
    "output_folder",
    "write_output_files",
    "write_outputs",
]

REPORT_OUTPUTS = ("report.html", "figures")
ANALYZE_OUTPUTS = ("result.json", "model.json", "lines.csv", *REPORT_OUTPUTS)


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
    "channel",
    "R_fn_tot",
    "fc_cycles_per_sample",
    "fc_hz",
    "alpha_raw",
    "paper_flags",
    "R_joint",
    "R_joint_se",
    "R_model",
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
]


def _cells(values: Any) -> list[Any]:
    """CSV cells of an array: Python numbers (repr, as the JSON has them), NaN as an empty cell."""
    a = np.asarray(values)
    if a.dtype.kind == "f":
        return [None if v != v or v in (np.inf, -np.inf) else v for v in a.tolist()]
    return a.tolist()


def _flag_cells(flags: Any) -> list[str]:
    from .noise.estimators._base import flag_names

    f = np.asarray(flags, np.int64)
    names = {int(u): ";".join(flag_names(int(u))) for u in np.unique(f)}
    return [names[v] for v in f.tolist()]


def lines_csv(result: Any) -> str:
    """One row per line/segment and channel of an :class:`~tlsnoise.analysis.AnalysisResult`,
    built column by column from the estimators' arrays (linear in the number of lines)."""
    segs = result.series.segments
    noise = result.noise
    common = {
        "column": [s.column for s in segs],
        "segment": [s.segment for s in segs],
        "row_start": [s.row_start for s in segs],
        "row_stop": [s.row_stop for s in segs],
        "n": [s.n for s in segs],
    }
    cross = noise.cross.get("phi,lam")
    m = len(segs)
    rc = _cells(cross.r_c) if cross is not None else [None] * m
    c0 = _cells(cross.corr0) if cross is not None else [None] * m
    per_channel = []
    for c in CHANNELS:
        ch = noise.channels[c]
        p, j, q = ch.paper, ch.models.fits["wn+fgn"], ch.models.fits["wn+powerlaw"]
        cols = [
            common["column"],
            common["segment"],
            common["row_start"],
            common["row_stop"],
            common["n"],
            [c] * m,
            _cells(p.R_fn_tot),
            _cells(p.fc_cycles_per_sample),
            _cells(p.fc_hz),
            _cells(p.alpha_raw),
            _flag_cells(p.flags),
            _cells(100 * j["R"]),
            _cells(100 * j.se["R"]),
            _cells(100 * j["R_model"]),
            _cells(j["H"]),
            _cells(j.se["H"]),
            _cells(j["sigma2_wn"]),
            _cells(j["sigma2_fn"]),
            _flag_cells(j.flags),
            _cells(q["d"]),
            _cells(100 * q["R"]),
            [str(b) for b in ch.models.best_bic.tolist()],
            rc,
            c0,
        ]
        per_channel.append(list(zip(*cols, strict=True)))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(LINE_FIELDS)
    # the channels of a line together, line after line
    w.writerows(itertools.chain.from_iterable(zip(*per_channel, strict=True)))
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
) -> dict[str, Path]:
    """Write every output of an :class:`~tlsnoise.analysis.AnalysisResult` into ``out``, as a whole
    (:func:`output_folder`); returns the final paths."""
    with output_folder(out, force, [source]) as folder:
        paths = write_output_files(result, folder.path, source, command, figures)
    return {k: folder.final(v) for k, v in paths.items()}


def write_output_files(
    result: Any, out: str | Path, source: str, command: list[str], figures: bool = True
) -> dict[str, Path]:
    """Write the output files into the folder ``out`` (a staging folder of :func:`output_folder`)."""
    from .report import write_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    many = len(result.series.segments) > LINES_IN_RESULT_MAX
    doc = result.to_dict(per_line=not many)
    if many:
        doc["lines_file"] = "lines.csv"
    doc["options"]["command"] = list(command)
    model = build_model(result, source, command)
    paths = {"result": out / "result.json", "model": out / "model.json", "lines": out / "lines.csv"}
    write_json(paths["model"], model)
    with atomic_write(paths["lines"], "w", encoding="utf-8", newline="") as fh:
        fh.write(lines_csv(result))
    doc["model"] = model
    # indented for reading, except for large scans, where the indenting encoder would dominate the run
    write_json(paths["result"], doc, 2 if len(result.series.segments) <= INDENT_MAX_LINES else None)
    if figures:
        paths["report"] = write_report(json.loads(paths["result"].read_text()), out, model)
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
