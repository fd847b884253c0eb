"""The likelihood-ratio test of a source's presence (stage 6 of :func:`~.judgement.judge_at_optimum`):
near the identification rule's limit the Wald standard error of a variance near 0 is not reliable,
so a source called identified with a relative SE above :data:`PRESENCE_SE` must also beat its
absence (the model refitted without it) by :data:`LR_PRESENT`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ...errors import TlsnoiseError
from .params import IDX, SOURCES, with_values
from .spectral import Optimum, SpectralModel, fisher_scoring

__all__ = ["LR_PRESENT", "PRESENCE_SE", "presence_test"]

PRESENCE_SE = 0.1  # relative SE of sigma above which a source's presence is tested by likelihood ratio
LR_PRESENT = 7.815  # chi-square(3) 95 %: a source's three parameters against its absence
# the refit without a source stops once its test is settled: below LR_PRESENT (it only falls), or so
# far above that the steps left could not bring it there at PRESENCE_GAIN_MARGIN times the recent gain
PRESENCE_GAIN_MARGIN = 10.0
FISHER_MAX_ITER = 300  # fisher_scoring's default


def presence_test(model: SpectralModel, opt: Optimum, free: Any, params: dict) -> dict[str, float]:
    """The likelihood-ratio test of each source that the rule calls identified with a relative SE
    above :data:`PRESENCE_SE` (closer to the rule's limit, where the Wald SE of a variance near 0 is
    not reliable): ``-2 log L`` of the fit without that source, the others refitted, against the
    best.  Returns the sources whose ratio stays below :data:`LR_PRESENT` with their ratios."""
    out = {}
    for s in SOURCES:
        p = params[s]
        if not p["identified"]["sigma"] or p["se"]["sigma"] <= PRESENCE_SE * p["sigma"]:
            continue
        th = with_values(
            opt.theta, **{f"a_{s}": 0.0, f"c_{s}": 0.0, "c_x": 0.0 if s != "r" else opt.theta[IDX["c_x"]]}
        )
        fr = free.copy()
        fr[[IDX[f"a_{s}"], IDX[f"c_{s}"], IDX[f"H_{s}"]]] = False
        if s != "r":
            fr[IDX["c_x"]] = False
        try:
            o = fisher_scoring(model, th, fr, max_iter=FISHER_MAX_ITER, decided=_settled(opt.neg2loglik))
        except TlsnoiseError:
            continue
        lr = o.neg2loglik - opt.neg2loglik
        if lr < LR_PRESENT:
            out[s] = float(lr)
    return out


def _settled(best: float) -> Callable[[float, list[float], int], bool]:
    """When the refit of :func:`presence_test` has settled its test: its ratio against ``best`` is below
    :data:`LR_PRESENT` (absent: the refit only lowers it further), or above it by more than the
    steps left could gain at :data:`PRESENCE_GAIN_MARGIN` times the largest of the last five gains
    (present: on the real floor the range's ratio is about 1.1e6 and its refit crawled 300 steps)."""

    def decided(L: float, gains: list[float], it: int) -> bool:
        lr = L - best
        if lr < LR_PRESENT:
            return True
        return lr - PRESENCE_GAIN_MARGIN * max(gains[-5:]) * (FISHER_MAX_ITER - it) > LR_PRESENT

    return decided
