"""One target of an analysis (:class:`TargetSpec`), its arguments checked when it is made: the
Python API validates at the front door, with the fields the command line names."""

from __future__ import annotations

import os
from dataclasses import dataclass

from ..errors import TlsnoiseError
from ..extraction.roi import Region

__all__ = ["TargetSpec", "scan_path"]


def scan_path(value: object, field: str = "scan") -> str:
    """``value`` (a ``str``, :class:`os.PathLike` or ``bytes`` file name) as a ``str`` path."""
    if isinstance(value, (str, bytes, os.PathLike)):
        p = os.fsdecode(os.fspath(value))
        if p:
            return p
    raise TlsnoiseError(f"expected the path of a scan file, got {value!r}", field=field)


@dataclass(frozen=True)
class TargetSpec:
    """One target of a multi-target analysis: a scan file, its scan index and region.

    Parameters
    ----------
    path
        The scan file (``str``, :class:`pathlib.Path` or ``bytes``; kept as ``str``).
    region
        A :class:`~tlsnoise.extraction.roi.Region`, or ``None`` for the whole scan.
    scan_index
        The scan's number in a multi-scan file (an integer >= 0).
    name
        The target's name in the outputs, or ``None``.
    """

    path: str
    region: Region | None = None
    scan_index: int = 0
    name: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", scan_path(self.path))
        if self.region is not None and not isinstance(self.region, Region):
            raise TlsnoiseError(
                f"expected a Region (tlsnoise.extraction.roi.Region) or None, got {self.region!r}",
                field="region",
            )
        i = self.scan_index
        if isinstance(i, bool) or not isinstance(i, int) or i < 0:
            raise TlsnoiseError(f"expected an integer >= 0, got {i!r}", field="scan_index")
        if self.name is not None and not isinstance(self.name, str):
            raise TlsnoiseError(f"expected a string or None, got {self.name!r}", field="name")
