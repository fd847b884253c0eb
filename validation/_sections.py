"""Write one section of a generated Markdown page, keeping the others (validation scripts)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_section(path: str | Path, title: str, heading: str, body: str) -> None:
    """Replace the section ``heading`` (a ``## `` line up to the next ``## `` line) of ``path``, or
    append it; a new file starts with ``title``.  Written to a temporary file, then renamed."""
    path = Path(path)
    text = path.read_text() if path.exists() else f"{title}\n\n"
    lines = text.splitlines()
    new = [heading, "", *body.rstrip("\n").splitlines(), ""]
    if heading in lines:
        i = lines.index(heading)
        j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
        lines[i:j] = new
    else:
        if lines and lines[-1] != "":
            lines.append("")
        lines.extend(new)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write("\n".join(lines).rstrip("\n") + "\n")
    os.replace(tmp, path)
