"""``python -m tlsnoise.change.m3c2ep_worker IN.npz OUT.npz``: py4dgeo's M3C2EP in a process of its
own (:func:`tlsnoise.change.m3c2.m3c2ep_lod`)."""

from __future__ import annotations

import sys

from .m3c2 import run_m3c2ep

if __name__ == "__main__":
    run_m3c2ep(sys.argv[1], sys.argv[2])
