"""Writing the outputs of ``analyze``: ``result.json``, ``model.json``, ``lines.csv``, ``figures/`` and
``report.html``, all together (:class:`~tlsnoise.io.transaction.OutputFolder`: the files are staged in
a hidden sibling folder and swapped in as a whole).  An existing file in that namespace must be an
unchanged tlsnoise output unless ``force``; other files in the folder are kept.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from .errors import TlsnoiseError
from .io.atomic import atomic_write, read_json, write_json
from .io.transaction import OutputFolder
from .model import build_model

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


def lines_csv(doc: dict[str, Any]) -> str:
    """One row per line/segment and channel."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(LINE_FIELDS)
    for ln in doc["lines"]:
        for c, ch in ln["channels"].items():
            p, j, q = ch["paper"], ch["joint_wn_fgn"], ch["joint_wn_powerlaw"]
            cross = ln.get("cross", {})
            w.writerow(
                [
                    ln["column"],
                    ln["segment"],
                    ln["row_start"],
                    ln["row_stop"],
                    ln["n"],
                    c,
                    p["R_fn_tot"],
                    p["fc_cycles_per_sample"],
                    p["fc_hz"],
                    p["alpha_raw"],
                    ";".join(p["flags"]),
                    j["R_fn_tot"],
                    j["R_se"],
                    j["R_model"],
                    j["H"],
                    j["H_se"],
                    j["sigma2_wn"],
                    j["sigma2_fn"],
                    ";".join(j["flags"]),
                    q["d"],
                    q["R_fn_tot"],
                    ch["best_model"],
                    cross.get("r_c"),
                    cross.get("corr0"),
                ]
            )
    return buf.getvalue().replace(",None", ",")


INDENT_MAX_LINES = 2000  # result.json of more lines is written on one line (same content)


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
    doc = result.to_dict()
    doc["options"]["command"] = list(command)
    model = build_model(result, source, command)
    paths = {"result": out / "result.json", "model": out / "model.json", "lines": out / "lines.csv"}
    write_json(paths["model"], model)
    with atomic_write(paths["lines"], "w", encoding="utf-8", newline="") as fh:
        fh.write(lines_csv(doc))
    doc["model"] = model
    # indented for reading, except for large scans, where the indenting encoder would dominate the run
    write_json(paths["result"], doc, 2 if len(doc["lines"]) <= INDENT_MAX_LINES else None)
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
