"""The package layout shows the pipeline: imports only go down the layers, the CLI uses public names,
and the writers estimate nothing (every import counted, also those inside functions)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
# bottom to top; a module may import its own layer and the ones below
LAYERS = [
    "core",
    "geometry",
    "scan",
    "io",
    "extraction",
    "noise",
    "model",
    "adjustment",
    "simulation",
    "report",
    "change",  # change detection: M3C2 (py4dgeo) with the model's LoD, writes its own outputs
    "pipeline",
    "cli",
    "api",  # the package root re-exports the public names
]
CORE = {"_version", "choices", "errors", "units", "observations", "presets", "progress", "signals", "memory"}
# what the writers may use of the noise package: result types and flags, no estimator
WRITER_NOISE = {"tlsnoise.noise.estimators.results", "tlsnoise.noise.sources.results"}


def layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "api"
    if parts[1] in CORE:
        return "core"
    return parts[1]


def imports() -> list[tuple[str, int, str, list[str]]]:
    """``(importing module, line, imported module, names)`` for every tlsnoise import in src."""
    out = []
    for p in sorted((SRC / "tlsnoise").rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        pkg = parts[-1] == "__init__"
        here = ".".join(parts[:-1] if pkg else parts)
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.ImportFrom):
                if n.level:
                    base = here.split(".") if pkg else here.split(".")[:-1]
                    base = base[: len(base) - (n.level - 1)]
                    mod = ".".join(base + ([n.module] if n.module else []))
                else:
                    mod = n.module or ""
                if mod.split(".")[0] == "tlsnoise":
                    out.append((here, n.lineno, mod, [a.name for a in n.names]))
            elif isinstance(n, ast.Import):
                out += [(here, n.lineno, a.name, []) for a in n.names if a.name.split(".")[0] == "tlsnoise"]
    return out


IMPORTS = imports()


def test_every_layer_is_a_package_or_core_module():
    tops = {p.name for p in (SRC / "tlsnoise").iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert tops - {"data"} <= set(LAYERS), tops - set(LAYERS)
    mods = {p.stem for p in (SRC / "tlsnoise").glob("*.py")} - {"__init__"}
    assert mods <= CORE | {"scan"}, mods - CORE


def test_imports_only_go_down_the_layers():
    up = [
        f"{here}:{line} imports {mod}"
        for here, line, mod, _ in IMPORTS
        if LAYERS.index(layer(mod)) > LAYERS.index(layer(here))
    ]
    assert up == []


def test_the_cli_uses_public_names_only():
    bad = [
        f"{here}:{line} {mod} {names}"
        for here, line, mod, names in IMPORTS
        if layer(here) == "cli"
        and layer(mod) != "cli"
        and (
            any(part.startswith("_") and part != "_version" for part in mod.split("."))
            or any(n.startswith("_") and n != "__version__" for n in names)
        )
    ]
    assert bad == []


def test_no_module_imports_private_names_of_another_package():
    bad = [
        f"{here}:{line} {mod} {names}"
        for here, line, mod, names in IMPORTS
        if mod.rsplit(".", 1)[0] != here.rsplit(".", 1)[0]
        and any(n.startswith("_") and n != "__version__" for n in names)
    ]
    assert bad == []


@pytest.mark.parametrize("writer", ["tlsnoise.report"])
def test_writers_import_no_estimator(writer):
    bad = [
        f"{here}:{line} {mod}"
        for here, line, mod, _ in IMPORTS
        if here.startswith(writer)
        and mod.startswith(("tlsnoise.noise", "tlsnoise.adjustment", "tlsnoise.extraction.lmeds"))
        and mod not in WRITER_NOISE
    ]
    assert bad == []


def test_every_import_resolves():
    """Also the imports inside functions, which only run on some paths."""
    import importlib.util

    missing = [
        f"{here}:{line} {mod}" for here, line, mod, _ in IMPORTS if importlib.util.find_spec(mod) is None
    ]
    assert missing == []


# modules still over the limit, with the ceiling they may not grow past (none since the source fit's
# judgement moved to noise/sources/judgement.py)
OVER_LIMIT: dict[str, int] = {}


def test_no_module_is_over_600_lines():
    big = {}
    for p in sorted((SRC / "tlsnoise").rglob("*.py")):
        n = len(p.read_text().splitlines())
        rel = p.relative_to(SRC).as_posix()
        if n > OVER_LIMIT.get(rel, 600):
            big[rel] = n
    assert not big, big
