"""Distributions of durations (delivery and execution times): int64 ns, never negative.

Examples
--------
>>> d = Distribution.parse("gamma:min=150us,mean=200us,shape=2")
>>> d.kind, d.p["min"]
('gamma', 150000.0)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from ..units import parse_duration_ns

I64 = npt.NDArray[np.int64]


_KIND_PARAMS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "normal": ("mean", "std"),
    "lognormal": ("median", "sigma", "min"),
    "gamma": ("mean", "shape", "min"),
    "shifted-gamma": ("min", "mean", "shape"),
    "uniform": ("low", "high"),
    "empirical": (),
}
_ALIASES = {"const": "constant", "gauss": "normal", "emp": "empirical", "sgamma": "shifted-gamma"}
# Parameters that are plain numbers, not durations.
_DIMENSIONLESS = {"shape", "sigma"}


@dataclass(frozen=True)
class Distribution:
    """A distribution of non-negative durations (int64 ns).

    Kinds and parameters (durations in ns, ``shape``/``sigma`` dimensionless):

    - ``constant``: ``value``
    - ``normal``: ``mean``, ``std`` (negative draws are clipped to 0)
    - ``lognormal``: ``median``, ``sigma``, optional ``min`` (shift)
    - ``gamma``: ``mean``, ``shape``, optional ``min`` (then ``mean`` includes the shift)
    - ``shifted-gamma``: ``min``, ``mean``, ``shape`` (same as gamma with ``min``)
    - ``uniform``: ``low``, ``high``
    - ``empirical``: ``values`` (resampled with replacement)

    Examples
    --------
    >>> Distribution.parse("const:200us").sample(np.random.default_rng(0), 2).tolist()
    [200000, 200000]
    >>> Distribution.parse("gamma:min=150us,mean=200us,shape=2").mean_ns()
    200000.0
    """

    kind: str = "constant"
    params: tuple[tuple[str, float], ...] = (("value", 0.0),)
    values: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        kind = _ALIASES.get(self.kind, self.kind)
        object.__setattr__(self, "kind", kind)
        if kind not in _KIND_PARAMS:
            raise ParameterError(
                f"distribution: unknown kind {self.kind!r} (known: {', '.join(_KIND_PARAMS)})"
            )
        object.__setattr__(self, "params", tuple((str(k), float(v)) for k, v in self.params))
        object.__setattr__(self, "values", tuple(int(v) for v in self.values))
        self._check()

    @property
    def p(self) -> dict[str, float]:
        return dict(self.params)

    def _check(self) -> None:
        p = self.p
        allowed = set(_KIND_PARAMS[self.kind])
        unknown = set(p) - allowed
        if unknown:
            raise ParameterError(
                f"distribution {self.kind}: unknown parameter {sorted(unknown)[0]!r} "
                f"(known: {', '.join(sorted(allowed)) or 'none'})"
            )
        required = {
            "constant": ("value",),
            "normal": ("mean", "std"),
            "lognormal": ("median", "sigma"),
            "gamma": ("mean", "shape"),
            "shifted-gamma": ("min", "mean", "shape"),
            "uniform": ("low", "high"),
            "empirical": (),
        }[self.kind]
        for name in required:
            if name not in p:
                raise ParameterError(f"distribution {self.kind}: missing parameter {name!r}")
        for name, v in p.items():
            if not math.isfinite(v):
                raise ParameterError(f"distribution {self.kind}: {name} must be finite, got {v!r}")
            if v < 0:
                raise ParameterError(f"distribution {self.kind}: {name} must be >= 0, got {v!r}")
        if self.kind in ("gamma", "shifted-gamma"):
            if p["shape"] <= 0:
                raise ParameterError(f"distribution {self.kind}: shape must be > 0, got {p['shape']!r}")
            if p["mean"] <= p.get("min", 0.0):
                raise ParameterError(
                    f"distribution {self.kind}: mean ({p['mean']:g} ns) must exceed min ({p.get('min', 0.0):g} ns)"
                )
        if self.kind == "uniform" and p["high"] < p["low"]:
            raise ParameterError(f"distribution uniform: high ({p['high']:g}) < low ({p['low']:g})")
        if self.kind == "lognormal" and p["median"] <= 0:
            raise ParameterError("distribution lognormal: median must be > 0")
        if self.kind == "empirical":
            if not self.values:
                raise ParameterError("distribution empirical: needs at least one value")
            if min(self.values) < 0:
                raise ParameterError("distribution empirical: values must be >= 0 ns")

    # constructors
    @classmethod
    def constant(cls, value_ns: int) -> Distribution:
        return cls("constant", (("value", value_ns),))

    @classmethod
    def empirical(cls, values_ns: npt.ArrayLike) -> Distribution:
        return cls("empirical", (), tuple(int(v) for v in np.asarray(values_ns, dtype=np.int64).ravel()))

    @classmethod
    def parse(cls, text: str) -> Distribution:
        """Parse ``"const:200us"``, ``"normal:mean=200us,std=30us"``,
        ``"gamma:min=150us,mean=200us,shape=2"``, ``"uniform:low=0,high=1ms"``,
        ``"lognormal:median=200us,sigma=0.5"``, ``"empirical:100us,200us,350us"``.

        A bare duration (``"200us"``) is a constant.  Bare numbers are seconds.
        """
        s = text.strip()
        kind, sep, rest = s.partition(":")
        if not sep:
            try:
                return cls.constant(parse_duration_ns(s))
            except ValueError:
                raise ParameterError(f"distribution: cannot parse {text!r}") from None
        kind = _ALIASES.get(kind.strip().lower(), kind.strip().lower())
        if kind not in _KIND_PARAMS:
            raise ParameterError(
                f"distribution: unknown kind {kind!r} in {text!r} (known: {', '.join(_KIND_PARAMS)})"
            )
        items = [x.strip() for x in rest.split(",") if x.strip()]
        try:
            if kind == "empirical":
                return cls.empirical([parse_duration_ns(x) for x in items])
            if kind == "constant" and len(items) == 1 and "=" not in items[0]:
                return cls.constant(parse_duration_ns(items[0]))
            params: list[tuple[str, float]] = []
            for item in items:
                name, eq, value = item.partition("=")
                if not eq:
                    raise ParameterError(f"distribution: expected name=value in {text!r}, got {item!r}")
                name = name.strip().lower()
                params.append((name, float(value) if name in _DIMENSIONLESS else parse_duration_ns(value)))
        except ValueError as exc:
            if isinstance(exc, ParameterError) and str(exc).startswith("distribution:"):
                raise
            raise ParameterError(f"distribution: cannot parse {text!r}: {exc}") from None
        return cls(kind, tuple(params))

    def mean_ns(self) -> float:
        """The distribution's mean (before the clip at 0 for ``normal``)."""
        p = self.p
        if self.kind == "constant":
            return p["value"]
        if self.kind in ("normal", "gamma", "shifted-gamma"):
            return p["mean"]
        if self.kind == "uniform":
            return (p["low"] + p["high"]) / 2
        if self.kind == "lognormal":
            return p.get("min", 0.0) + p["median"] * math.exp(p["sigma"] ** 2 / 2)
        return float(np.mean(self.values))

    def max_ns(self) -> float:
        """An upper bound if one exists (inf for unbounded kinds)."""
        p = self.p
        if self.kind == "constant":
            return p["value"]
        if self.kind == "uniform":
            return p["high"]
        if self.kind == "empirical":
            return float(max(self.values))
        return math.inf

    def sample(self, rng: np.random.Generator, n: int) -> I64:
        """Draw ``n`` durations, int64 ns, never negative."""
        p = self.p
        if self.kind == "constant":
            return np.full(n, int(round(p["value"])), dtype=np.int64)
        if self.kind == "normal":
            x = rng.normal(p["mean"], p["std"], n)
        elif self.kind == "lognormal":
            x = p.get("min", 0.0) + p["median"] * np.exp(rng.normal(0.0, p["sigma"], n))
        elif self.kind in ("gamma", "shifted-gamma"):
            lo = p.get("min", 0.0)
            x = lo + rng.gamma(p["shape"], (p["mean"] - lo) / p["shape"], n)
        elif self.kind == "uniform":
            x = rng.uniform(p["low"], p["high"], n)
        else:
            return rng.choice(np.asarray(self.values, dtype=np.int64), size=n, replace=True)
        return np.maximum(np.rint(x), 0).astype(np.int64)

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"kind": self.kind}
        doc.update(dict(self.params))
        if self.values:
            doc["values"] = list(self.values)
        return doc

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Distribution:
        d = dict(doc)
        kind = d.pop("kind")
        values = d.pop("values", ())
        return cls(kind, tuple(d.items()), tuple(values))

    def __str__(self) -> str:
        if self.kind == "empirical":
            return f"empirical:<{len(self.values)} values>"
        return self.kind + ":" + ",".join(f"{k}={v:g}" for k, v in self.params)


def as_distribution(value: Distribution | str | int) -> Distribution:
    """Accept a Distribution, a spec string, or a constant in ns."""
    if isinstance(value, Distribution):
        return value
    if isinstance(value, str):
        return Distribution.parse(value)
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return Distribution.constant(int(value))
    raise ParameterError(f"not a distribution: {value!r}")
