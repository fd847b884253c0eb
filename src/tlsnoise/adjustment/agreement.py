"""Do the two epochs' stochastic models agree?  And the conservative deformation test when they do not.

``deform`` estimates a model from each epoch.  Two scans of one set-up share one instrument noise, so
their models should agree within their standard errors; when they do not (the time model chosen by the
data differs, the range model differs, or a channel's sigma differs beyond its joint standard error),
at most one of them describes both epochs, and a test that fits each epoch with its own model mixes a
right covariance with a wrong one (``docs/validation_deformation.md``).

The conservative test (:func:`choose_conservative`) applies each epoch's model to *both* epochs,
runs the congruence test of :func:`tlsnoise.adjustment.deformation.congruence_test` under each (the
statistic ``T = D^T Sigma_D^+ D`` of Sec. 3.3 of Kermarrec & Hartmann 2021, ``Sigma_D = Sigma_x1 +
Sigma_x2``), and keeps the one with the larger p-value: H0 is rejected only when it is rejected under
both models.  If either model is the true one, the false-alarm rate is then at most alpha (the
rejection region is contained in that of the test under the true model), within the ``<= 2 alpha``
that the two tests' union bound would give.  When one model's ``Sigma_D`` dominates the other's (the
usual case: the continuous time model adds covariance across lines; a larger sigma scales it), the
larger p-value is that of the larger covariance, the model with the larger offset variance; ties
(p-values below the Monte Carlo resolution) go to the larger offset variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..model.stochastic import StochasticModel
from ..observations import CHANNELS
from ..units import ARCSEC

__all__ = ["JOINT_SE", "ModelsDiffer", "choose_conservative", "model_differences"]

JOINT_SE = 3.0  # sigmas differ when |s1 - s2| > JOINT_SE sqrt(se1^2 + se2^2)

TIME_SAY = {"continuous": "flicker continuous in time", "lines_independent": "lines independent"}


def _sigma_se(m: StochasticModel, c: str) -> float | None:
    """The standard error of channel ``c``'s sigma in the model file (``None``: a prior, none given)."""
    se = ((m.meta.get("se") or {}).get(c) or {}).get("sigma")
    return float(se) if se is not None and math.isfinite(se) and se > 0 else None


def _fmt_sigma(c: str, v: float) -> str:
    return f"{1e3 * v:.4f} mm" if c == "r" else f'{v / ARCSEC:.3f}"'


def model_differences(m1: StochasticModel, m2: StochasticModel, n_se: float = JOINT_SE) -> list[str]:
    """What differs between the two epochs' models, one phrase each (empty: they agree).

    Compared: the time model (``time.kind``), the range model (``range_model.kind`` of the model file,
    where both files give one) and each channel's ``sigma``, which differs when
    ``|s1 - s2| > n_se sqrt(se1^2 + se2^2)`` (a sigma held at the prior contributes no SE; two priors
    are compared only when both have none, and then not judged).

    Parameters
    ----------
    m1, m2
        The models of epoch 1 and 2.
    n_se
        How many joint standard errors make a difference (default 3).

    Returns
    -------
    list of str
        E.g. ``["time model: epoch 1 lines independent, epoch 2 flicker continuous in time",
        "r sigma 0.2500 mm vs 0.3100 mm (4.1 joint SE)"]``.
    """
    out: list[str] = []
    k1, k2 = m1.time.kind, m2.time.kind
    if k1 != k2:
        out.append(f"time model: epoch 1 {TIME_SAY[k1]}, epoch 2 {TIME_SAY[k2]}")
    r1 = (m1.meta.get("range_model") or {}).get("kind")
    r2 = (m2.meta.get("range_model") or {}).get("kind")
    if r1 is not None and r2 is not None and r1 != r2:
        out.append(f"range model: epoch 1 {r1}, epoch 2 {r2}")
    for c in CHANNELS:
        if c not in m1.channels or c not in m2.channels:
            continue
        s1, s2 = m1.channels[c].sigma, m2.channels[c].sigma
        e1, e2 = _sigma_se(m1, c), _sigma_se(m2, c)
        if e1 is None and e2 is None:
            continue
        joint = math.hypot(e1 or 0.0, e2 or 0.0)
        if abs(s1 - s2) > n_se * joint:
            out.append(
                f"{c} sigma {_fmt_sigma(c, s1)} vs {_fmt_sigma(c, s2)} ({abs(s1 - s2) / joint:.1f} joint SE)"
            )
    return out


@dataclass(frozen=True)
class ModelsDiffer:
    """The two epochs' models disagree: the ``reasons`` (:func:`model_differences`), the epoch whose
    model the conservative test used for both epochs (``used``, 1 or 2), each candidate's test
    (``candidates[k]``: ``T, k, p, reject`` of the fully populated VCM and the sd of the normal
    offset [m] under epoch ``k + 1``'s model), and ``own_models``: the test with each epoch fitted
    with its own model (what ``deform`` ran before it compared the models)."""

    reasons: list[str]
    used: int
    candidates: list[dict[str, Any]]
    own_models: dict[str, Any]
    rule: str = field(
        default="each epoch's model applied to both epochs; the test with the larger p-value decides "
        "(H0 rejected only if rejected under both models; ties: the larger offset variance)"
    )

    def message(self) -> str:
        """One line: which differ, how, and which model the test used."""
        sd = 1e3 * self.candidates[self.used - 1]["offset_sd"]
        return (
            f"the epochs' models differ ({'; '.join(self.reasons)}): conservative test, epoch "
            f"{self.used}'s model for both epochs (offset sd {sd:.4f} mm; rejects only if both models do)"
        )

    def to_dict(self) -> dict[str, Any]:
        """As ``deform --json`` prints it (``models_differ``)."""
        return {
            "reasons": list(self.reasons),
            "message": self.message(),
            "used_model_of_epoch": self.used,
            "rule": self.rule,
            "candidates": [dict(c) for c in self.candidates],
            "own_models": dict(self.own_models),
        }


def choose_conservative(candidates: list[dict[str, Any]]) -> int:
    """The index (0 or 1) of the candidate test that decides: the larger p-value, ties broken by the
    larger offset variance (``offset_sd``).  See the module docstring for why."""
    a, b = candidates
    if a["p"] != b["p"]:
        return 0 if a["p"] > b["p"] else 1
    return 0 if a["offset_sd"] >= b["offset_sd"] else 1
