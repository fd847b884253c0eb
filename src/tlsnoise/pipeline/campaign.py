"""``tlsnoise campaign``: several settings (resolutions, laser frequencies) analysed in one run.

The paper's workflow (Sec. 3, Table 2 and Fig. 5): the same targets scanned at several settings,
one analysis per setting, then the statistics side by side and straight lines against the laser
measuring frequency.  A campaign file (TOML) names the settings, each with its scans or targets::

    title = "Z+F 5016, panel at 20 m"      # optional

    [options]                 # analysis options of every setting (the analyze flags, '_' for '-')
    sigma_range = 0.3         # prior range sd [mm]
    sigma_angle = 2.0         # prior angle sd [arcsec]
    min_length = 128

    [[setting]]
    name = "EH"               # the setting's folder under --out
    preset = "EH"             # or f_laser = 1016000.0 [Hz]
    scans = ["eh_facing.ptx", "eh_yaw70.ptx"]   # each scan one plane, the whole scan
    [[setting.target]]        # and/or targets as in a --targets file
    scan = "eh_site.ptx"
    box = "-10:10,-10:10,-1.95:-1.75"

    [[setting]]
    name = "SH"
    preset = "SH"
    scans = ["sh_facing.ptx"]
    [setting.options]         # options of this setting only
    min_length = 64

Paths are relative to the campaign file's folder.  Each setting is one task (an ``analyze`` of its
targets: one plane per target, one source model) run on the chosen executor; its folder under
``--out`` is what ``tlsnoise analyze`` writes, plus ``task.json`` (the task's hash).  A setting whose
inputs (file contents), options and tlsnoise version hash as recorded is not analysed again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .._version import __version__
from ..errors import TlsnoiseError
from .options import CLI_DEFAULTS, AnalysisOptions

__all__ = ["SCHEMA", "Campaign", "Setting", "read_campaign", "run_campaign", "setting_kwargs"]

SCHEMA = "tlsnoise.campaign/1"
TASK_FILE = "task.json"
CAMPAIGN_OUTPUTS = ("campaign.json", "campaign.html", "calibration.json", "calibration.png")
SETTING_OUTPUTS = ("result.json", "model.json", "lines.csv", "report.html", "figures", TASK_FILE)

# option -> (accepted Python types, check, description): the analyze flags, in the CLI's units
_POS = (lambda v: v > 0, "a positive number")
_NONNEG = (lambda v: v >= 0, "a number >= 0")
OPTIONS: dict[str, tuple[tuple[type, ...], Any, str]] = {
    "sigma_range": ((int, float), *_POS),
    "sigma_range_ppm": ((int, float), *_NONNEG),
    "sigma_angle": ((int, float), *_POS),
    "sigma_phi": ((int, float), *_POS),
    "sigma_lam": ((int, float), *_POS),
    "observations": ((str,), lambda v: v in ("polar", "cartesian"), "'polar' or 'cartesian'"),
    "gaps": ((str,), lambda v: v in ("keep", "split", "concat"), "'keep', 'split' or 'concat'"),
    "max_gap": ((int,), lambda v: v >= 0, "an integer >= 0"),
    "min_length": (
        (int, str),
        lambda v: v == "auto" or (isinstance(v, int) and v >= 8),
        'an integer >= 8 or "auto"',
    ),
    "detrend": ((str,), lambda v: v in ("constant", "linear"), "'constant' or 'linear'"),
    "paper_method": ((str,), lambda v: v in ("time", "frequency"), "'time' or 'frequency'"),
    "zero_phase": ((bool,), lambda v: True, "true or false"),
    "debiased": ((bool,), lambda v: True, "true or false"),
    "range_model": ((str,), None, "a range model"),
    "seed": ((int,), lambda v: v >= 0, "an integer >= 0"),
    "auto_threshold": ((int, float), *_POS),
    "report": ((bool,), lambda v: True, "true or false"),
    "rescale_prior": ((bool,), lambda v: True, "true or false"),
    "line_period": ((int, float), *_POS),
    "time_model": (
        (str,),
        lambda v: v in ("auto", "continuous", "lines_independent"),
        "'auto', 'continuous' or 'lines_independent'",
    ),
}
# the defaults: those of AnalysisOptions (one definition), in the CLI's units, and the campaign's own
DEFAULTS: dict[str, Any] = {
    **CLI_DEFAULTS,
    **{f.name: f.default for f in fields(AnalysisOptions) if f.name in OPTIONS},
    "auto_threshold": 5.0,
    "report": True,
}
SETTING_KEYS = {"name", "preset", "f_laser", "scans", "target", "options"}
TOP_KEYS = {"title", "options", "setting"}


@dataclass(frozen=True)
class Setting:
    """One setting of a campaign: its laser measuring frequency, targets and analysis options."""

    name: str
    f_laser: float
    preset: str | None
    targets: tuple[Any, ...]  # TargetSpec
    options: dict[str, Any] = field(default_factory=dict)  # every option of OPTIONS, CLI units


@dataclass(frozen=True)
class Campaign:
    """A campaign file, read and checked (:func:`read_campaign`)."""

    path: Path
    title: str
    settings: tuple[Setting, ...]


def _options(doc: Any, path: Path, where: str) -> dict[str, Any]:
    from ..noise.sources import RANGE_MODELS

    if not isinstance(doc, dict):
        raise TlsnoiseError("expected a table of options", path=str(path), field=where)
    out = {}
    spelt: dict[str, str] = {}
    for k, v in doc.items():
        key = k.replace("-", "_")
        if key in spelt:
            raise TlsnoiseError(
                f"given twice, as {spelt[key]!r} and {k!r}", path=str(path), field=f"{where}.{k}"
            )
        spelt[key] = k
        if key not in OPTIONS:
            raise TlsnoiseError(
                f"unknown option {k!r} (expected one of {sorted(OPTIONS)})",
                path=str(path),
                field=f"{where}.{k}",
            )
        types, ok, what = OPTIONS[key]
        if key == "range_model":
            ok, what = (lambda x: x in ("auto", *RANGE_MODELS)), f"one of {['auto', *RANGE_MODELS]}"
        good = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
        if good and isinstance(v, float):
            good = math.isfinite(v)
        if not good or not ok(v):
            raise TlsnoiseError(f"expected {what}, got {v!r}", path=str(path), field=f"{where}.{k}")
        out[key] = v
    return out


def read_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (see the module docstring); every scan must exist."""
    from ..presets import get_preset
    from .spec import TargetSpec
    from .targets import check_table, parse_targets, read_toml

    p = Path(path)
    doc = read_toml(p, "the campaign file")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        raise TlsnoiseError(f"unknown key(s) {sorted(unknown)} (expected {sorted(TOP_KEYS)})", path=str(p))
    base = {**DEFAULTS, **_options(doc.get("options", {}), p, "options")}
    items = doc.get("setting")
    if not isinstance(items, list) or not items:
        raise TlsnoiseError("expected one or more [[setting]] tables", path=str(p), field="setting")
    settings, names = [], set()
    for i, s in enumerate(items):
        where = f"setting[{i + 1}]"
        check_table(s, SETTING_KEYS, p, where, "setting")
        name = s.get("name")
        if not isinstance(name, str) or not name or name != Path(name).name or name.startswith("."):
            raise TlsnoiseError(
                f"expected a name usable as a folder name (no '/', not starting with '.'), got {name!r}",
                path=str(p),
                field=f"{where}.name",
            )
        if name in names:
            raise TlsnoiseError(f"two settings are named {name!r}", path=str(p), field=f"{where}.name")
        if name.lower() in CAMPAIGN_OUTPUTS:
            raise TlsnoiseError(
                f"{name!r} is the name of a campaign output ({', '.join(CAMPAIGN_OUTPUTS)}); choose "
                "another setting name",
                path=str(p),
                field=f"{where}.name",
            )
        names.add(name)
        preset = s.get("preset")
        if ("preset" in s) == ("f_laser" in s):
            raise TlsnoiseError(
                "give either preset (EH, UH, SH, H) or f_laser [Hz]", path=str(p), field=f"{where}.preset"
            )
        if preset is not None:
            try:
                f_laser = get_preset(str(preset)).f_laser_hz
            except TlsnoiseError as exc:
                raise TlsnoiseError(exc.message, path=str(p), field=f"{where}.preset") from None
        else:
            from ..presets import check_f_laser

            f_laser = check_f_laser(s["f_laser"], f"{where}.f_laser", str(p))
        scans = s.get("scans", [])
        if not isinstance(scans, list) or not all(isinstance(x, str) and x for x in scans):
            raise TlsnoiseError("expected a list of scan files", path=str(p), field=f"{where}.scans")
        targets = []
        for j, sc in enumerate(scans):
            sp = Path(sc) if Path(sc).is_absolute() else p.parent / sc
            if not sp.is_file():
                raise TlsnoiseError(f"no such scan file: {sp}", path=str(p), field=f"{where}.scans[{j + 1}]")
            targets.append(TargetSpec(str(sp)))
        tables = s.get("target", [])
        if not isinstance(tables, list):
            raise TlsnoiseError("expected [[setting.target]] tables", path=str(p), field=f"{where}.target")
        targets += parse_targets(tables, p, f"{where}.")
        if not targets:
            raise TlsnoiseError(
                "expected scans = [...] or [[setting.target]] tables", path=str(p), field=f"{where}.scans"
            )
        opts = {**base, **_options(s.get("options", {}), p, f"{where}.options")}
        settings.append(Setting(name, float(f_laser), preset, tuple(targets), opts))
    title = doc.get("title", p.stem)
    if not isinstance(title, str):
        raise TlsnoiseError(f"expected a string, got {title!r}", path=str(p), field="title")
    return Campaign(p, title, tuple(settings))


def setting_kwargs(setting: Setting) -> dict[str, Any]:
    """The keyword arguments of :func:`tlsnoise.pipeline.analysis.analyze_targets` for a setting,
    through :class:`~tlsnoise.pipeline.options.AnalysisOptions` (units converted there: mm, arcsec
    and ppm to metres, radians and fractions)."""

    o = {k: v for k, v in setting.options.items() if k not in ("report", "auto_threshold")}
    return AnalysisOptions.from_cli_units({**o, "f_laser": setting.f_laser}).pipeline_kwargs()


def task_hash(setting: Setting) -> str:
    """SHA-256 of what a setting's analysis depends on: the contents of its scan files, its targets'
    regions, its options, ``f_laser`` and the tlsnoise version."""
    from ..io.transaction import file_sha256

    digests: dict[str, str] = {}
    targets = []
    for t in setting.targets:
        if t.path not in digests:
            digests[t.path] = file_sha256(t.path)
        region = t.region.to_dict() if t.region is not None else None
        targets.append(
            {"file": digests[t.path], "region": region, "scan_index": t.scan_index, "name": t.name}
        )
    doc = {
        "tlsnoise": __version__,
        "f_laser": setting.f_laser,
        "options": setting.options,
        "targets": targets,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _analyze_setting(task: tuple[Setting, str, str, bool, str, list[str]]) -> str:
    """One task (in a worker): analyse a setting into its folder; returns the folder."""
    from threadpoolctl import threadpool_limits

    setting, out, digest, force, inner, command = task
    # BLAS on one thread: beside other tasks its threads would busy-wait against the other workers
    # (measured: 4 settings on 2 processes 243 s with them, 8.8 s without); and on every executor, so
    # that the numbers are the same bits whichever executor ran the task (a multi-threaded matrix
    # product sums in another order: the plane's covariance differed by 1e-16 relative)
    try:
        with threadpool_limits(1):
            return _analyze_into(setting, out, digest, force, inner, command)
    except TlsnoiseError as exc:  # the error names its setting
        raise TlsnoiseError(f"setting '{setting.name}': {exc}") from exc


def _analyze_into(
    setting: Setting, out: str, digest: str, force: bool, inner: str, command: list[str]
) -> str:
    from ..io.atomic import write_json
    from ..report.outputs import output_folder, write_output_files
    from .multi import analyze_targets
    from .single import analyze_file

    kw = setting_kwargs(setting)
    specs = list(setting.targets)
    folder = output_folder(out, force, [t.path for t in specs], namespace=SETTING_OUTPUTS)
    with folder:
        if len(specs) == 1:
            t = specs[0]
            res = analyze_file(t.path, t.scan_index, region=t.region, **{**kw, "executor": inner})
        else:
            res = analyze_targets(specs, **{**kw, "executor": inner})
        write_output_files(
            res,
            folder.path,
            ", ".join(t.path for t in specs),
            [*command, f"[setting {setting.name}]"],
            figures=setting.options["report"],
        )
        write_json(folder.path / TASK_FILE, {"schema": "tlsnoise.campaign-task/1", "hash": digest})
    return out


def _reusable(folder: Path, digest: str, report: bool = True) -> bool:
    """A setting's folder holds an unchanged analysis made with this hash: every output there, each
    file its manifest lists present with its hash (a deleted model.json, report or figure means
    the setting is analysed again)."""
    from ..io.atomic import read_json
    from ..io.transaction import listed_files, owned_files

    task = folder / TASK_FILE
    listed, owned = listed_files(folder), owned_files(folder)
    required = {TASK_FILE, "result.json", "model.json", "lines.csv"} | ({"report.html"} if report else set())
    if not required <= owned or listed - owned:
        return False
    try:
        return read_json(task).get("hash") == digest
    except TlsnoiseError:
        return False


def run_campaign(
    campaign: Campaign,
    out: str | Path,
    *,
    executor: str = "processes",
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    command: list[str] | None = None,
) -> dict[str, Any]:
    """Analyse every setting of ``campaign`` into ``out/NAME`` (one task per setting on
    ``executor``; settings whose hash is unchanged are reused), then write ``campaign.json``, the
    calibration (paper Fig. 5: :func:`tlsnoise.pipeline.calibration.calibrate`, with two settings or more at
    different frequencies) and ``campaign.html``.  Returns the campaign document.

    Every output is checked before any work (an existing file that tlsnoise did not write is
    replaced only with ``force``); each setting's folder is written as a whole when its task ends.
    One campaign at a time writes into ``out`` (:func:`~tlsnoise.io.transaction.exclusive_run`).
    """
    from ..io.transaction import exclusive_run

    existed = os.path.lexists(out)
    try:
        with exclusive_run(out, "tlsnoise campaign"):
            return _run_campaign(campaign, Path(out), executor, workers, scheduler, force, command)
    except BaseException:
        if not existed:  # a failed first run leaves no empty folder (settings already done stay)
            with contextlib.suppress(OSError):
                os.rmdir(out)
        raise


def _run_campaign(
    campaign: Campaign,
    out: Path,
    executor: str,
    workers: int | None,
    scheduler: str | None,
    force: bool,
    command: list[str] | None,
) -> dict[str, Any]:
    from ..io.transaction import OutputFiles
    from ..progress import reporter
    from ..report.outputs import load_result, output_folder
    from .executors import run_chunks

    command = command or ["tlsnoise", "campaign", str(campaign.path)]
    files = OutputFiles([out / f for f in CAMPAIGN_OUTPUTS], force=force)
    folders = {s.name: out / s.name for s in campaign.settings}
    for s in campaign.settings:  # refused now, not after hours of work
        output_folder(folders[s.name], force, [t.path for t in s.targets], namespace=SETTING_OUTPUTS)
    rep = reporter()
    rep.start("hash inputs", total=len(campaign.settings), unit="settings")
    digests = {}
    for s in campaign.settings:
        digests[s.name] = task_hash(s)
        rep.advance(1)
    todo = [
        s
        for s in campaign.settings
        if not _reusable(folders[s.name], digests[s.name], bool(s.options.get("report", True)))
    ]
    # the settings run in parallel; inside a task the lines run serially (no nested pools)
    inner = "auto" if executor == "serial" else "serial"
    tasks = [(s, str(folders[s.name]), digests[s.name], force, inner, list(command)) for s in todo]
    rep.start("settings", total=len(tasks), unit="settings")
    if tasks:
        n = min(len(tasks), workers) if workers else None
        run_chunks(_analyze_setting, tasks, executor if len(tasks) > 1 else "serial", scheduler, n)
    docs = [load_result(folders[s.name] / "result.json") for s in campaign.settings]
    doc = campaign_document(campaign, docs, {s.name: s not in todo for s in campaign.settings}, digests)
    from .calibration import calibrate

    freqs = {s.f_laser for s in campaign.settings}
    cal = calibrate(docs, [s.name for s in campaign.settings]) if len(freqs) >= 2 else None
    doc["calibration"] = cal
    if cal is None:
        doc["notes"].append("one laser frequency only: no calibration lines (paper Fig. 5) are fitted")
    rep.start("write")
    from ..io.atomic import write_json
    from ..report.campaign import write_campaign_report

    with files:
        write_json(files.tmp(out / "campaign.json"), doc)
        if cal is not None:
            write_json(files.tmp(out / "calibration.json"), cal)
        write_campaign_report(
            doc,
            files.tmp(out / "campaign.html"),
            files.tmp(out / "calibration.png") if cal is not None else None,
        )
    rep.close()
    return doc


def _mean(summary: dict[str, Any], c: str, q: str) -> float | None:
    return (summary.get(c, {}).get(q) or {}).get("mean")


def _pooled(doc: dict[str, Any], c: str) -> dict[str, Any]:
    """The pooled white + fGn fit of a channel (``model.json`` ``residual_channels``): R [%] and H with
    their SEs, the one-sided bounds where they sit at a bound, and the adequacy verdict."""
    pc = ((doc.get("model") or {}).get("residual_channels") or {}).get(c) or {}
    se = pc.get("se") or {}
    return {
        "R_pooled": None if pc.get("R") is None else 100 * pc["R"],
        "R_pooled_se": None if se.get("R") is None else 100 * se["R"],
        "H_pooled": pc.get("H"),
        "H_pooled_se": se.get("H"),
        "bounds": pc.get("bounds") or {},
        "adequacy": (pc.get("adequacy") or {}).get("verdict"),
    }


def campaign_document(
    campaign: Campaign, docs: list[dict[str, Any]], reused: dict[str, bool], digests: dict[str, str]
) -> dict[str, Any]:
    """``campaign.json`` without the calibration: per setting the source estimates (the noise of the
    observations, where identified) and the paper's residual statistics (Table 2)."""
    rows = []
    for s, d in zip(campaign.settings, docs, strict=True):
        src = (d.get("sources") or {}).get("sources") or {}
        sm = d["summary"]
        rows.append(
            {
                "name": s.name,
                "preset": s.preset,
                "f_laser_hz": s.f_laser,
                "folder": s.name,
                "report": f"{s.name}/report.html" if s.options["report"] else None,
                "reused": reused[s.name],
                "hash": digests[s.name],
                "targets": [t.get("name") for t in d.get("targets") or []],
                "sources": {
                    c: {
                        k: src[c].get(k)
                        for k in ("sigma", "R", "H", "se", "identified", "flicker", "note")
                        if k in src[c]
                    }
                    for c in src
                },
                "source_error": (d.get("sources") or {}).get("error"),
                "residual": {
                    c: {
                        **{q: _mean(sm, c, q) for q in ("R_fn_tot", "fc_hz", "R_joint", "H")},
                        **_pooled(d, c),
                    }
                    for c in ("r", "phi", "lam")
                },
                "r_c": (sm.get("r_c") or {}).get("mean"),
            }
        )
    return {
        "schema": SCHEMA,
        "tlsnoise_version": __version__,
        "title": campaign.title,
        "file": str(campaign.path),
        "units": "sigma in metres (range) and radians (angles); R_fn_tot and R_joint in %; fc in Hz",
        "settings": rows,
        "notes": [],
    }
