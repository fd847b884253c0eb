"""The ``--targets`` file of ``tlsnoise analyze``: several targets (planes) in one or several scans.

TOML, one ``[[target]]`` table per target; paths relative to the file's folder; angles in degrees
and lengths in metres, as on the command line::

    [[target]]
    scan = "facing.ptx"
    name = "facing"              # optional (default: file name and number)
    cols = "120:480"             # optional region criteria, as --cols/--rows/--lam/--phi/--box
    box = "-10:10,-10:10,-1.95:-1.75"
    scan_index = 0               # optional

    [[target]]
    scan = "site.ptx"
    lam = "30:40"
    plane = "0.0,0.0,-1.0,1.5,0.004"   # optional: within 4 mm of the plane n.x = d (NX,NY,NZ,D,TOL)

:func:`scene_targets` finds the planar patches of scans (``analyze --scene``), chooses among them by
the information they add to the source parameters (:mod:`tlsnoise.noise.sources.choice`), and
:func:`targets_toml` writes them as such a file, re-runnable with ``--targets``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import TlsnoiseError
from ..units import DEG

__all__ = [
    "check_table",
    "parse_targets",
    "read_targets",
    "read_toml",
    "scene_patches",
    "scene_targets",
    "targets_origin",
    "targets_toml",
]

SCENE_TOLERANCE_K = 6.0  # a patch's region: within this many of its rms of its plane (at least 2 mm)

KEYS = {"scan", "name", "cols", "rows", "lam", "phi", "box", "scan_index", "auto_plane", "plane", "exclude"}


def _pair(text: Any, where: str, path: str, cast=float) -> tuple:
    if not isinstance(text, str):
        raise TlsnoiseError(f"expected a string LOW:HIGH, got {text!r}", path=path, field=where)
    try:
        a, b = text.split(":")
        lo, hi = cast(a), cast(b)
    except ValueError:
        raise TlsnoiseError(f"expected LOW:HIGH, got {text!r}", path=path, field=where) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise TlsnoiseError(f"expected finite LOW < HIGH, got {text!r}", path=path, field=where)
    return lo, hi


def _bool(v: Any, path: str, where: str) -> bool:
    if not isinstance(v, bool):
        raise TlsnoiseError(f"expected true or false, got {v!r}", path=path, field=where)
    return v


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; unreadable or invalid TOML is a :class:`TlsnoiseError` naming the file."""
    p = Path(path)
    if p.exists() and not p.is_file():  # a FIFO or a device would block or never end
        raise TlsnoiseError(f"{what} is not a regular file", path=str(p))
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise TlsnoiseError(f"not valid TOML: {exc}", path=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TlsnoiseError(f"cannot read {what}: {exc}", path=str(p)) from None


def check_table(t: Any, keys: set[str], path: Path, where: str, kind: str) -> dict[str, Any]:
    """``t`` is a TOML table (``[[kind]]``) whose keys are all in ``keys``; else a
    :class:`TlsnoiseError` naming the file and the table."""
    if not isinstance(t, dict):
        raise TlsnoiseError(f"expected a [[{kind}]] table", path=str(path), field=where)
    unknown = set(t) - keys
    if unknown:
        raise TlsnoiseError(
            f"unknown key(s) {sorted(unknown)} (expected {sorted(keys)})", path=str(path), field=where
        )
    return t


def read_targets(path: str | Path) -> list[Any]:
    """The :class:`~tlsnoise.pipeline.analysis.TargetSpec` list of a targets file (see the module
    docstring)."""
    p = Path(path)
    doc = read_toml(p, "the targets file")
    unknown = set(doc) - {"target", "origin"}
    if unknown:
        raise TlsnoiseError(
            f"unknown key(s) or table(s) {sorted(unknown)} (expected [[target]] and origin)", path=str(p)
        )
    items = doc.get("target")
    if not isinstance(items, list) or not items:
        raise TlsnoiseError("expected one or more [[target]] tables", path=str(p), field="target")
    return parse_targets(items, p)


def targets_origin(path: str | Path) -> tuple[float, float, float] | None:
    """The scanner position ``origin = "X,Y,Z"`` [m] of a targets file (``analyze --scene --origin``
    records it: its planes are in the coordinates with the origin subtracted), or ``None``."""
    from ..io.checks import parse_origin

    p = Path(path)
    o = read_toml(p, "the targets file").get("origin")
    if o is None:
        return None
    if not isinstance(o, str):
        raise TlsnoiseError(f'expected origin = "X,Y,Z" in metres, got {o!r}', path=str(p), field="origin")
    try:
        return tuple(float(v) for v in parse_origin(o))  # type: ignore[union-attr]
    except TlsnoiseError as exc:
        raise TlsnoiseError(exc.message, path=str(p), field="origin") from None


def parse_targets(items: list[Any], path: Path, prefix: str = "") -> list[Any]:
    """The :class:`~tlsnoise.pipeline.analysis.TargetSpec` of ``[[target]]`` tables read from ``path`` (scan
    paths relative to its folder); ``prefix`` names the tables' place in the file for errors."""
    from ..extraction.roi import Region
    from .spec import TargetSpec

    p = Path(path)
    out = []
    for i, t in enumerate(items):
        where = f"{prefix}target[{i + 1}]"
        check_table(t, KEYS, p, where, "target")
        scan = t.get("scan")
        if not isinstance(scan, str) or not scan:
            raise TlsnoiseError('expected the scan file (scan = "PATH")', path=str(p), field=f"{where}.scan")
        sp = Path(scan)
        sp = sp if sp.is_absolute() else p.parent / sp
        if not sp.is_file():
            raise TlsnoiseError(f"no such scan file: {sp}", path=str(p), field=f"{where}.scan")
        box = None
        if "box" in t:
            parts = t["box"].split(",") if isinstance(t["box"], str) else []
            if len(parts) != 3:
                raise TlsnoiseError(
                    f"expected XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX, got {t['box']!r}",
                    path=str(p),
                    field=f"{where}.box",
                )
            box = tuple(_pair(q, f"{where}.box", str(p)) for q in parts)
        plane = _plane(t["plane"], str(p), f"{where}.plane") if "plane" in t else None
        exclude = ()
        if "exclude" in t:
            ex = t["exclude"]
            if not isinstance(ex, list):
                raise TlsnoiseError(
                    f"expected a list of planes NX,NY,NZ,D,TOL, got {ex!r}",
                    path=str(p),
                    field=f"{where}.exclude",
                )
            exclude = tuple(_plane(x, str(p), f"{where}.exclude[{i + 1}]") for i, x in enumerate(ex))
        idx = t.get("scan_index", 0)
        if not isinstance(idx, int) or isinstance(idx, bool) or idx < 0:
            raise TlsnoiseError(
                f"expected an integer >= 0, got {idx!r}", path=str(p), field=f"{where}.scan_index"
            )
        region = Region(
            cols=_pair(t["cols"], f"{where}.cols", str(p), int) if "cols" in t else None,
            rows=_pair(t["rows"], f"{where}.rows", str(p), int) if "rows" in t else None,
            lam=tuple(v * DEG for v in _pair(t["lam"], f"{where}.lam", str(p))) if "lam" in t else None,
            phi=tuple(v * DEG for v in _pair(t["phi"], f"{where}.phi", str(p))) if "phi" in t else None,
            box=box,
            auto_plane=_bool(t.get("auto_plane", False), str(p), f"{where}.auto_plane"),
            plane=plane,
            exclude=exclude,
        )
        name = t.get("name")
        if name is not None and not isinstance(name, str):
            raise TlsnoiseError(f"expected a string, got {name!r}", path=str(p), field=f"{where}.name")
        out.append(TargetSpec(str(sp), region, idx, name))
    return out


def _plane(text: Any, path: str, where: str) -> tuple[tuple[float, float, float], float, float]:
    """``"NX,NY,NZ,D,TOL"``: a unit normal, the plane's distance and a tolerance > 0 [m]."""
    parts = text.split(",") if isinstance(text, str) else []
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if len(vals) != 5 or abs(math.hypot(*vals[:3]) - 1.0) > 1e-6 or not vals[4] > 0:
        raise TlsnoiseError(
            "expected NX,NY,NZ,D,TOL (a unit normal, the distance and a tolerance > 0 in metres), "
            f"got {text!r}",
            path=path,
            field=where,
        )
    return (vals[0], vals[1], vals[2]), vals[3], vals[4]


@dataclass(frozen=True)
class ScenePicture:
    """What the picture of one scan's patches shows (:func:`tlsnoise.report.figures.preview_figure`):
    its overview (image, patch cells), each patch's number over all scans and whether it was chosen."""

    path: str
    overview: Any
    labels: list[str]
    chosen: list[bool]


def _map_jobs(fn: Any, jobs: list) -> list:
    """``[fn(j) for j in jobs]`` on local processes where there are several CPUs and jobs."""
    import os

    from .executors import run_chunks

    many = len(jobs) > 1 and (os.cpu_count() or 1) > 1
    return run_chunks(fn, jobs, "processes" if many else "serial")


def scene_patches(
    paths: list[str],
    scan_index: int = 0,
    max_patches: int = 6,
    origin: Any = None,
    options: Any = None,
    prior: Any = None,
    columns: Any = None,
) -> tuple[list[tuple[str, Any]], Any, list[dict[str, Any]], list[ScenePicture], dict]:
    """The planar patches of the scans at ``paths`` (largest first, numbered so over all scans), the
    choice among them by the information they add to the source parameters at the prior's sigmas
    (:func:`tlsnoise.noise.sources.choice.choose_patches`, at most ``max_patches``), the rejected
    candidates' records, what the picture of each scan shows, and the scans read (by
    :func:`~tlsnoise.pipeline.analysis.scan_key`: ``analyze_targets`` takes the targets' points from
    them instead of reading the files again)."""
    from ..extraction.patches import find_patches
    from ..extraction.roi import region_overview
    from ..extraction.target import PolarPrior
    from ..io import read_scan
    from ..noise.sources.choice import choose_patches
    from ..scan import summarize
    from .executors import SideJob
    from .multi import HeldScan, scan_key
    from .sameness import same_content

    for i, a in enumerate(paths):  # the same points twice would enter the source model twice
        for b in paths[:i]:
            if same_content(a, b):
                raise TlsnoiseError(
                    f"the scans {b} and {a} are the same points "
                    f"({'the same file' if Path(a).resolve() == Path(b).resolve() else 'copies'}): each "
                    "would count twice and the standard errors shrink as if there were twice the data; "
                    "give each scan once",
                    field="scan",
                )
    found = []
    rejected: list[dict[str, Any]] = []
    why = []
    views = []
    scans = {}
    beside: list[Any] = []  # each scan's summary and picture, computed beside the search (forked)
    held = []
    try:
        for path in paths:
            scan = read_scan(path, scan_index, origin=origin, columns=columns)
            beside.append(SideJob([(summarize, (scan,), {})]))
            search = find_patches(scan, options, _map_jobs)
            beside.append(SideJob([(region_overview, (scan,), {"scene": search})]))
            held.append((scan_key(path, scan_index), scan))
            for p in search.patches:
                found.append((path, scan, p))
            for r in search.rejected:
                rejected.append({"scan": str(path), "chosen": False, **r})
            views.append((str(path), search.patches))
            why.append(f"{Path(path).name}: {search.why_none()}")
        if not found:
            raise TlsnoiseError(
                f"no planar patch found in the scan(s) ({'; '.join(why)}); or give the targets (--targets, "
                "or a region)",
                field="scene",
            )
        found.sort(key=lambda x: -x[2].n_points)
        pr = prior or PolarPrior()
        choice = choose_patches(
            [(s, p) for _, s, p in found], {"r": pr.range_a, "phi": pr.phi, "lam": pr.lam}, max_patches
        )
        done = [job.results()[0] for job in beside]
    finally:
        for job in beside:
            job.close()
    overviews = done[1::2]
    for (key, scan), summary in zip(held, done[0::2], strict=True):
        scans[key] = HeldScan(scan, summary)
    number = {id(p): k for k, (_, _, p) in enumerate(found)}
    pictures = [
        ScenePicture(
            path,
            ov,
            [str(number[id(p)] + 1) for p in pats],
            [number[id(p)] in choice.chosen for p in pats],
        )
        for (path, pats), ov in zip(views, overviews, strict=True)
    ]
    return [(path, p) for path, _, p in found], choice, rejected, pictures, scans


def scene_targets(
    paths: list[str],
    scan_index: int = 0,
    max_patches: int = 6,
    origin: Any = None,
    options: Any = None,
    prior: Any = None,
    columns: Any = None,
) -> tuple[list[Any], dict[str, Any], list[ScenePicture], dict]:
    """The planar patches of the scans at ``paths`` chosen as targets (:func:`scene_patches`): each
    the cells' column and row window and the points within :data:`SCENE_TOLERANCE_K` rms (at least
    2 mm) of its plane, in the order chosen; and the ``scene`` entry of ``result.json``: a record per
    patch (the chosen with what they add and identify, the others with the reason), the Cramer-Rao
    relative SE of each sigma with the chosen set at the assumed noise, the targets file's name; the
    pictures of the scans' patches; and the scans read (for ``analyze_targets(scans=...)``)."""
    from ..extraction.roi import Region
    from ..noise.sources.choice import ASSUMED_SHAPE
    from .spec import TargetSpec

    found, choice, records, pictures, scans = scene_patches(
        paths, scan_index, max_patches, origin, options, prior, columns
    )
    planes = {
        k: (tuple(float(x) for x in p.normal), float(p.d), max(SCENE_TOLERANCE_K * p.rms_m, 0.002))
        for k, (_, p) in enumerate(found)
        if k in choice.chosen
    }
    for k, (path, p) in enumerate(found):
        rec = {
            "scan": str(path),
            "chosen": k in choice.chosen,
            "patch": k + 1,
            **p.to_dict(),
            "identifies_alone": choice.alone[k],
            "information_gain": choice.gain[k],
        }
        if k in choice.chosen:
            rec["order"] = choice.chosen.index(k) + 1
        else:
            rec["reason"] = choice.reasons.get(k, "not chosen")
        records.append(rec)
    specs = []
    for k in choice.chosen:
        path, p = found[k]
        region = Region(
            cols=(int(p.cols.min()), int(p.cols.max()) + 1),
            rows=(int(p.rows.min()), int(p.rows.max()) + 1),
            plane=planes[k],
            # the other chosen patches of the same scan: no point near two planes in two targets
            exclude=tuple(q for j, q in planes.items() if j != k and found[j][0] == path),
        )
        specs.append(TargetSpec(str(path), region, scan_index, f"{Path(path).name} patch {k + 1}"))
    scene = {
        "patches": records,
        "crb_relative_se": choice.se,
        "assumed": {**choice.assumed, "R": ASSUMED_SHAPE[0], "H": ASSUMED_SHAPE[1]},
        "targets_file": "targets.toml",
    }
    return specs, scene, pictures, scans


def toml_string(text: str) -> str:
    r"""``text`` as a TOML basic string: quote, backslash and control characters escaped.

    >>> toml_string('it\'s "a"\tb.ptx')
    '"it\'s \\"a\\"\\tb.ptx"'
    """
    short = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
    out = []
    for ch in str(text):
        if ch in short:
            out.append(short[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def targets_toml(specs: list[Any], folder: Path, origin: Any = None) -> str:
    """The targets as a ``--targets`` file whose scan paths are relative to ``folder`` where they can
    be (absolute otherwise); ``origin``: the scanner position subtracted from the points (recorded:
    the planes are in those coordinates)."""
    import os

    out = ["# written by tlsnoise analyze --scene: the planar patches it used (re-run with --targets)", ""]
    if origin is not None:
        out[1:1] = [f'origin = "{",".join(f"{float(v):.17g}" for v in origin)}"', ""]
    for t in specs:
        try:
            scan = os.path.relpath(Path(t.path).resolve(), Path(folder).resolve())
        except ValueError:
            scan = str(Path(t.path).resolve())
        r = t.region
        out.append("[[target]]")
        out.append(f"scan = {toml_string(scan)}")
        out.append(f"name = {toml_string(t.name)}")
        if r.cols is not None:
            out.append(f'cols = "{r.cols[0]}:{r.cols[1]}"')
        if r.rows is not None:
            out.append(f'rows = "{r.rows[0]}:{r.rows[1]}"')
        fmt = lambda q: f"{q[0][0]:.12g},{q[0][1]:.12g},{q[0][2]:.12g},{q[1]:.12g},{q[2]:.6g}"  # noqa: E731
        if r.plane is not None:
            out.append(f'plane = "{fmt(r.plane)}"')
        if r.exclude:
            out.append("exclude = [" + ", ".join(f'"{fmt(q)}"' for q in r.exclude) + "]")
        if t.scan_index:
            out.append(f"scan_index = {t.scan_index}")
        out.append("")
    return "\n".join(out)
