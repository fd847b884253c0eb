"""The documentation stands alone: the API reference builds without warnings, every cross-reference
in a docstring resolves, and the docs link only to files inside the repository."""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").glob("*.md"))]


def _build_module():
    spec = importlib.util.spec_from_file_location("build_api", ROOT / "docs" / "build_api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip("pdoc")
    build = _build_module()
    pages = build.build(tmp_path / "api")  # warnings raise inside
    names = {p.relative_to(tmp_path / "api").as_posix() for p in pages}
    for m in build.MODULES:
        assert m.replace(".", "/") + ".html" in names, m
    page = (tmp_path / "api" / "tlsnoise" / "pipeline" / "analysis.html").read_text()
    assert "analyze_file" in page and "AnalysisResult" in page


ROLE = re.compile(r":(?:func|class|mod|meth|data|attr|exc):`~?([A-Za-z_][\w.]*)`")


def _resolve(name: str) -> bool:
    """``package.module.Object.attr``: import the longest module prefix, then getattr the rest."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        try:
            for p in parts[k:]:
                obj = getattr(obj, p)
        except AttributeError:
            return False
        return True
    return False


def _in_a_class(module: str, name: str) -> bool:
    """``name`` is an attribute of a class defined in ``module`` (a :meth: written inside it)."""
    import inspect

    mod = importlib.import_module(module)
    return any(
        hasattr(obj, name) for _, obj in inspect.getmembers(mod, inspect.isclass) if obj.__module__ == module
    )


def test_every_docstring_cross_reference_resolves():
    refs: dict[str, list[str]] = {}
    for f in sorted((ROOT / "src" / "tlsnoise").rglob("*.py")):
        text = f.read_text()
        mod = ".".join(f.relative_to(ROOT / "src").with_suffix("").parts).removesuffix(".__init__")
        for m in ROLE.finditer(text):
            name = m.group(1)
            # absolute (tlsnoise., numpy., scipy.), or relative to the module, its package or a class
            candidates = [name, f"{mod}.{name}", f"{mod.rsplit('.', 1)[0]}.{name}"]
            if not (any(_resolve(c) for c in candidates) or ("." not in name and _in_a_class(mod, name))):
                refs.setdefault(name, []).append(str(f.relative_to(ROOT)))
    assert not refs, f"unresolved cross-references: {refs}"


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_docs_cite_only_files_in_the_repository(doc):
    text = doc.read_text()
    for bad in ("SPEC.md", "../shared", "STYLE.md", "seed/000"):
        assert bad not in text, f"{doc.name} cites {bad}, which is not in the repository"
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        assert (doc.parent / target).exists(), f"{doc.name} links to {target}, which does not exist"


def test_build_command_runs(tmp_path):
    pytest.importorskip("pdoc")
    import subprocess

    res = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "build_api.py"), "--out", str(tmp_path / "api")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert "pages in" in res.stdout and (tmp_path / "api" / "index.html").is_file()
