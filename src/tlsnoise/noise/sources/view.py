"""The source fit as a statistical result (the pattern of statsmodels' results): named estimates,
standard errors, the labelled covariance, Wald intervals and a printable summary table.

:class:`~tlsnoise.noise.sources.results.SourceFit` builds these once, on first use
(``fit.params``, ``fit.bse``, ``fit.parameters``, ``fit.cov_params()``, ``fit.conf_int()``,
``fit.summary()``).  The parameters are those of the corrected Eq. 7 per source ``s`` (``r``,
``phi``, ``lam``): ``sigma_s`` [m or rad], ``R_s`` (the flicker share of the variance) and ``H_s``,
named ``"r.sigma"``, ``"r.R"``, ``"r.H"``, ... as in ``estimation["names"]``.  Values are in SI
units; only the printed table uses millimetres and arcseconds.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri, stdtrit

from ...units import ARCSEC, MM
from .params import H_HI, H_LO, NAMES, SE_SHAPE, SOURCES

__all__ = [
    "LabelledMatrix",
    "Named",
    "Parameter",
    "SourceResults",
    "SourceSummary",
    "parameter_table",
    "sigma_line",
    "wald",
]

SHAPES = ("sigma", "R", "H")  # the user's parameters of one source
# the table's units: (factor from SI, unit) per source
TABLE_UNITS = {"r": (1 / MM, " mm"), "phi": (1 / ARCSEC, '"'), "lam": (1 / ARCSEC, '"')}
NAN2 = (math.nan, math.nan)


class Named(dict):
    """A ``dict`` whose keys are also attributes, and whose dotted keys reach into nested levels.

    ``params.r.sigma`` is ``params["r"]["sigma"]`` is ``params["r.sigma"]``; everything a ``dict``
    does still works (iteration, ``json.dumps``, ``==`` with a plain ``dict``).

    Examples
    --------
    >>> p = Named({"r": Named({"sigma": 3e-4})})
    >>> p.r.sigma == p["r"]["sigma"] == p["r.sigma"] == 3e-4
    True
    """

    __slots__ = ()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no entry {name!r} (there are: {', '.join(map(str, self))})") from None

    def __missing__(self, key: Any) -> Any:
        if isinstance(key, str) and "." in key:
            head, tail = key.split(".", 1)
            if head in self:
                return self[head][tail]
        raise KeyError(key)

    def __dir__(self) -> list[str]:
        return [*super().__dir__(), *(k for k in self if isinstance(k, str) and k.isidentifier())]


def wald(value: float, se: float, alpha: float = 0.05, dof: int | None = None) -> tuple[float, float]:
    """The Wald interval ``value -/+ q se``, ``q = z_(1 - alpha/2)`` (Student's ``t`` with ``dof``
    degrees of freedom when given: the fit's few-lines rule); NaN when ``se`` is not finite.

    Parameters
    ----------
    value, se
        The estimate and its standard error (the same unit).
    alpha
        One minus the confidence level, in (0, 1).
    dof
        ``None`` (normal quantile) or the degrees of freedom of a ``t`` quantile (``G - 1`` for a
        cluster-robust SE from ``G`` lines).

    Returns
    -------
    tuple of float
        ``(lower, upper)``.

    Examples
    --------
    >>> [round(x, 3) for x in wald(1.0, 0.1)]
    [0.804, 1.196]
    >>> [round(x, 3) for x in wald(1.0, 0.1, dof=7)]
    [0.764, 1.236]
    """
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if not (math.isfinite(value) and math.isfinite(se)):
        return NAN2
    q = float(ndtri(1 - alpha / 2)) if dof is None else float(stdtrit(dof, 1 - alpha / 2))
    return (value - q * se, value + q * se)


@dataclass(frozen=True)
class Parameter:
    """One parameter of the source model, typed.

    Attributes
    ----------
    value
        The estimate [m, rad or 1]; for a parameter that is not identified the value the model file
        holds (the prior, or ``H`` at the bound: see ``origin``).
    se
        The standard error (cluster-robust, with the systematic part of
        :data:`~tlsnoise.noise.sources.params.SYSTEMATIC_SE`): the square root of the diagonal of
        ``cov_params()``; NaN where not identified.
    identified
        Whether the identifiability rule (``SE / sigma <= 0.3``; ``SE <= 0.15`` for R and H) holds.
    reason
        Why not identified, or at a bound (``None`` when identified).
    ci95
        The 95 % Wald interval ``value -/+ 1.96 se``; ``(nan, nan)`` where not identified or at a bound
        (an interval at a limit is no result).
    name, unit, origin
        ``"r.sigma"`` etc., the SI unit, and where the value comes from (``"estimate"``, ``"prior"``,
        ``"bound"``).
    """

    value: float
    se: float
    identified: bool
    reason: str | None
    ci95: tuple[float, float]
    name: str = ""
    unit: str = ""
    origin: str = "estimate"

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON-ready values (non-finite numbers as ``None``)."""

        def fin(v: float) -> float | None:
            return v if math.isfinite(v) else None

        d = asdict(self)
        d["value"], d["se"] = fin(self.value), fin(self.se)
        d["ci95"] = [fin(v) for v in self.ci95]
        return d


def _reason(p: Mapping[str, Any], k: str) -> str | None:
    """Why ``k`` of the source entry ``p`` (a ``SourceFit.params`` entry) is not a plain estimate."""
    idf = p["identified"]
    if not idf["sigma"]:
        return p.get("note") or "not identified"
    if k == "sigma":
        return None
    if k == "R":
        if idf["R"]:
            return None
        if p.get("flicker"):
            return "at the bound 0: no flicker detected (the flicker variance is at 0)"
        if p.get("at_bound", {}).get("R"):
            return "at the bound 1: no white part"
        se = p["se"].get("R")
        return f"not identified: SE {se:.2g} above {SE_SHAPE}" if se is not None else "not identified"
    if idf["H"]:
        return None
    if p["origin"].get("H") == "bound":
        return p.get("H_note") or f"at the upper bound {H_HI}"
    if not idf["R"]:
        return "not identified: R is not (no flicker whose H could be measured)"
    if p.get("at_bound", {}).get("H"):
        return f"at a bound of its range [{H_LO}, {H_HI}]"
    if p.get("R", 0.0) <= 0.02:
        return "not identified: R at most 2 %, too little flicker to measure its H"
    se = p["se"].get("H")
    return f"not identified: SE {se:.2g} above {SE_SHAPE}" if se is not None else "not identified"


def parameter_table(params: Mapping[str, Mapping[str, Any]], dof: int | None = None) -> Named:
    """:class:`Parameter` records of every source's ``sigma``, ``R``, ``H``.

    Parameters
    ----------
    params
        ``SourceFit.params`` (per source ``sigma``, ``R``, ``H``, ``se``, ``identified``, ``origin``).
    dof
        The intervals' ``t`` degrees of freedom (few lines), or ``None`` (normal quantile).

    Returns
    -------
    Named
        ``table.r.sigma`` a :class:`Parameter`; its interval the Wald interval of :func:`wald`.
    """
    out = Named()
    for s in SOURCES:
        p = params[s]
        row = Named()
        for k in SHAPES:
            ident = bool(p["identified"][k])
            se_k = p["se"].get(k)
            se = float(se_k) if ident and se_k is not None else math.nan
            value = float(p[k])
            row[k] = Parameter(
                value,
                se,
                ident,
                _reason(p, k),
                wald(value, se, 0.05, dof) if ident else NAN2,
                f"{s}.{k}",
                p.get("unit", "") if k == "sigma" else "1",
                str(p["origin"].get(k, "estimate")),
            )
        out[s] = row
    return out


@dataclass(frozen=True)
class LabelledMatrix:
    """A square matrix with a name per row and column (the covariance of named parameters).

    ``m["r.sigma", "r.R"]`` is one element, ``np.asarray(m)`` the matrix; ``str(m)`` a labelled table.

    Attributes
    ----------
    names
        The parameters' names, in the matrix's order.
    values
        The ``(k, k)`` matrix (read-only).
    """

    names: tuple[str, ...]
    values: NDArray[np.float64]

    def __post_init__(self) -> None:
        v = np.array(self.values, dtype=float).reshape(len(self.names), len(self.names))
        v.setflags(write=False)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "values", v)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> NDArray[Any]:
        return np.array(self.values, dtype=dtype)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def shape(self) -> tuple[int, int]:
        """``(k, k)``."""
        return self.values.shape

    def index(self, name: str) -> int:
        """The row of ``name`` (a ``KeyError`` naming the known ones if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"{name!r} is not in the matrix (it holds {', '.join(self.names)})") from None

    def __getitem__(self, key: tuple[str, str]) -> float:
        a, b = key
        return float(self.values[self.index(a), self.index(b)])

    def corr(self) -> LabelledMatrix:
        """The correlation matrix ``C_ij / sqrt(C_ii C_jj)`` of a covariance."""
        d = np.sqrt(np.diag(self.values))
        with np.errstate(invalid="ignore", divide="ignore"):
            return LabelledMatrix(self.names, self.values / np.outer(d, d))

    def to_dict(self) -> dict[str, Any]:
        """``{"names": [...], "cov": [[...]]}``, the form of ``SourceFit.estimation``."""
        return {"names": list(self.names), "cov": self.values.tolist()}

    def __str__(self) -> str:
        w = max([8, *map(len, self.names)])
        head = " " * w + "".join(f"{n:>{w + 3}}" for n in self.names)
        rows = [
            f"{n:<{w}}" + "".join(f"{v:>{w + 3}.4g}" for v in row)
            for n, row in zip(self.names, self.values, strict=True)
        ]
        return "\n".join([head, *rows])

    def __repr__(self) -> str:
        return f"<LabelledMatrix {len(self.names)}x{len(self.names)}: {', '.join(self.names)}>"


def _fmt(v: float, f: float, digits: str = ".4g") -> str:
    return format(v * f, digits) if math.isfinite(v) else "nan"


def _cell(p: Parameter, s: str) -> str:
    """The value with its SE in the table's units (mm, arcsec, %)."""
    if p.name.endswith(".sigma"):
        f, u = TABLE_UNITS[s]
        if p.identified:
            return f"{_fmt(p.value, f)} ± {_fmt(p.se, f, '.2g')}{u}"
        return f"(prior {_fmt(p.value, f, '.3g')}{u})"
    if p.name.endswith(".R"):
        if p.identified:
            return f"{100 * p.value:.1f} ± {100 * p.se:.1f} %"
        return "0 (no flicker)" if p.reason and "no flicker" in p.reason else "–"
    if p.identified:
        return f"{p.value:.3f} ± {p.se:.3f}"
    return f"{p.value:.2f} (bound)" if p.origin == "bound" else "–"


@dataclass(frozen=True)
class SourceSummary:
    """The answer of a source fit as a table: ``print(fit.summary())``.

    Attributes
    ----------
    parameters
        Per source its ``sigma``, ``R``, ``H`` (:class:`Parameter`).
    info
        The fit's facts printed in the header (targets, points, ``-2 log L``, convergence, the data
        of the likelihood, the range model, the cross term ``rho``).
    notes
        The fit's notes (what the user should know about it).
    """

    parameters: Named
    info: dict[str, Any]
    notes: tuple[str, ...] = ()

    def rows(self) -> list[tuple[str, str, str, str, str]]:
        """Per source ``(source, sigma, R, H, status)`` as printed; ``status`` refers to the footnotes."""
        out = []
        for s in SOURCES:
            ps = self.parameters[s]
            missing = [k for k in SHAPES if not ps[k].identified]
            if not missing:
                status = "identified"
            elif "sigma" in missing:
                status = "not identified"
            else:
                status = f"{', '.join(missing)} not identified"
            out.append((s, *(_cell(ps[k], s) for k in SHAPES), status))
        return out

    def footnotes(self) -> list[str]:
        """``"source.name: reason"`` for every parameter that is not identified or sits at a bound
        (a source whose sigma is not identified: its sigma alone, R and H follow it)."""
        out = []
        for s in SOURCES:
            ps = self.parameters[s]
            for k in SHAPES if ps["sigma"].identified else ("sigma",):
                if ps[k].reason is not None:
                    out.append(f"{s}.{k}: {ps[k].reason}")
        return out

    def __str__(self) -> str:
        i = self.info
        tw = 100
        head = [
            "tlsnoise source model: white + fGn noise per observation (range r, angles phi, lam)",
            f"{i['n_targets']} target(s), {i['n_points']} points in {i['n_segments']} segments; "
            f"-2 log L {i['neg2loglik']:.6g}, {'converged' if i['converged'] else 'NOT converged'}",
            f"data: {i['likelihood']}; range model: {i['range_model']}",
        ]
        if i.get("rho") is not None:
            head.append(f"phi/lam flicker correlation rho: {i['rho']}")
        cols = ("source", "sigma", "R", "H", "status")
        rows = [cols, *self.rows()]
        w = [max(len(r[j]) for r in rows) for j in range(len(cols))]
        line = "-" * min(tw, sum(w) + 2 * (len(w) - 1))
        body = ["  ".join(c.ljust(w[j]) for j, c in enumerate(r)).rstrip() for r in rows]
        out = [*head, line, body[0], line, *body[1:], line]
        ci = []
        for s in SOURCES:
            for k, p in self.parameters[s].items():
                if p.identified:
                    f, u = {"sigma": TABLE_UNITS[s], "R": (100.0, " %"), "H": (1.0, "")}[k]
                    ci.append(f"{p.name} [{_fmt(p.ci95[0], f)}, {_fmt(p.ci95[1], f)}]{u}")
        if ci:
            kind = "Wald" if i.get("dof") is None else f"Wald (t, {i['dof']} degrees of freedom: few lines)"
            out += textwrap.wrap(f"95 % {kind} intervals: " + "; ".join(ci), tw, subsequent_indent="  ")
        foot = self.footnotes()
        for f in foot:
            out += textwrap.wrap(f, tw, subsequent_indent="  ")
        # the fit's notes, except those that repeat a reason above
        reasons = [f.split(": ", 1)[1] for f in foot]
        for n in self.notes:
            if not any(r in n for r in reasons):
                out += textwrap.wrap("note: " + n, tw, subsequent_indent="  ")
        return "\n".join(out)

    __repr__ = __str__

    def to_dict(self) -> dict[str, Any]:
        """The table as JSON-ready values: ``parameters`` (per source and name
        :meth:`Parameter.to_dict`), ``info`` and ``notes``."""
        return {
            "parameters": {s: {k: p.to_dict() for k, p in ps.items()} for s, ps in self.parameters.items()},
            "info": dict(self.info),
            "notes": list(self.notes),
        }


def range_model_text(rm: Mapping[str, Any]) -> str:
    """The range model in words: its kind with ``kappa`` and ``b`` where they are fitted."""
    kind = str(rm.get("kind", "constant"))
    se = rm.get("se") or {}
    parts = [
        f"{k} {float(rm[k]):.3g} ± {float(se[k]):.2g}"
        for k in ("kappa", "b")
        if se.get(k) is not None and math.isfinite(float(se[k]))
    ]
    return kind + (f" ({', '.join(parts)})" if parts else "")


def cross_text(cross: Mapping[str, Any] | None) -> str | None:
    """``rho`` with its SE (or "not identified"), ``None`` without the cross term."""
    if not cross:
        return None
    rho, se = float(cross["rho"]), cross["se"].get("rho")
    if cross["identified"].get("rho") and se is not None:
        return f"{rho:.3f} ± {float(se):.3f}"
    return f"{rho:.3f} (not identified)"


def sigma_line(parameters: Mapping[str, Mapping[str, Parameter]]) -> str:
    """``"sigma_r 0.2945±0.0042 mm, sigma_phi not identified, ..."``: the one-line view of the fit."""
    out = []
    for s, ps in parameters.items():
        p = ps["sigma"]
        if p.identified:
            f, u = TABLE_UNITS[s]
            out.append(f"sigma_{s} {_fmt(p.value, f)}±{_fmt(p.se, f, '.2g')}{u}")
        else:
            out.append(f"sigma_{s} not identified")
    return ", ".join(out)


class SourceResults:
    """The statistical view of a source fit, mixed into
    :class:`~tlsnoise.noise.sources.results.SourceFit` (which holds ``params``, ``estimation``,
    ``cov``, ``cross``, ``range_model``, ``notes`` and the counts); every view built once, on first use.
    """

    params: Named
    estimation: dict[str, Any] | None
    cov: NDArray[np.float64] | None
    cross: dict[str, Any] | None
    range_model: dict[str, Any]
    notes: list[str]
    n_targets: int
    n_points: int
    n_segments: int
    neg2loglik: float
    converged: bool
    likelihood: str
    few_lines: dict[str, Any] | None

    @property
    def _dof(self) -> int | None:
        """The intervals' degrees of freedom: ``G - 1`` with few lines, else ``None`` (normal)."""
        few = self.few_lines
        return int(few["n_clusters"]) - 1 if few else None

    def __repr__(self) -> str:
        return (
            f"<SourceFit: {sigma_line(self.parameters)}; {self.n_targets} target(s), {self.n_points} points>"
        )

    @cached_property
    def parameters(self) -> Named:
        """Per source its ``sigma``, ``R``, ``H`` as :class:`~tlsnoise.noise.sources.view.Parameter`
        (value, SE, identified, the reason when not, the 95 % Wald interval): ``parameters.r.sigma``."""
        return parameter_table(self.params, self._dof)

    @cached_property
    def bse(self) -> Named:
        """The standard errors of ``sigma`` [m, rad], ``R``, ``H`` per source (``bse.r.sigma``): the
        square roots of the diagonal of :meth:`cov_params`, NaN for a parameter not identified."""
        return Named({s: Named({k: p.se for k, p in ps.items()}) for s, ps in self.parameters.items()})

    @cached_property
    def _cov_params(self) -> LabelledMatrix:
        e = self.estimation or {"names": [], "cov": []}
        return LabelledMatrix(tuple(e["names"]), np.array(e["cov"], dtype=float))

    def cov_params(self) -> LabelledMatrix:
        """The covariance of the estimated ``sigma, R, H`` (names ``"r.sigma"``, ``"r.R"``, ...; SI
        units), the delta method on the cluster-robust covariance of ``theta``
        (:func:`~tlsnoise.noise.sources.results.estimation_covariance`): the parameters not
        identified are not in it."""
        return self._cov_params

    @cached_property
    def theta_cov(self) -> LabelledMatrix | None:
        """The covariance of the internal parameters ``theta``
        (:data:`~tlsnoise.noise.sources.params.NAMES`; the field ``cov`` labelled), or ``None``."""
        return None if self.cov is None else LabelledMatrix(NAMES, self.cov)

    def conf_int(self, alpha: float = 0.05) -> Named:
        """Wald intervals ``value -/+ z_(1 - alpha/2) SE`` of ``sigma``, ``R``, ``H`` per source (with
        fewer than 10 lines Student's ``t`` with ``G - 1`` degrees of freedom, as the fit's ``ci95``).

        Parameters
        ----------
        alpha
            One minus the confidence level, in (0, 1).

        Returns
        -------
        Named
            ``conf_int().r.sigma`` the ``(lower, upper)`` interval [m, rad or 1]; ``(nan, nan)`` for a
            parameter that is not identified or sits at a bound (``parameters.r.H.reason`` says which).
        """
        return Named(
            {
                s: Named(
                    {
                        k: wald(p.value, p.se, alpha, self._dof) if p.identified else NAN2
                        for k, p in ps.items()
                    }
                )
                for s, ps in self.parameters.items()
            }
        )

    def summary(self) -> SourceSummary:
        """The answer as a table (``print(fit.summary())``): per source sigma with its SE in mm or
        arcseconds, R, H, and what is not identified and why."""
        info = {
            "n_targets": self.n_targets,
            "n_points": self.n_points,
            "n_segments": self.n_segments,
            "neg2loglik": self.neg2loglik,
            "converged": self.converged,
            "likelihood": self.likelihood,
            "range_model": range_model_text(self.range_model),
            "rho": cross_text(self.cross),
            "dof": self._dof,
        }
        return SourceSummary(self.parameters, info, tuple(self.notes))

    def identified(self, source: str, name: str = "sigma") -> bool:
        """Whether the geometry identifies ``name`` of ``source`` (the rule of the package docstring)."""
        return bool(self.params[source]["identified"][name])
