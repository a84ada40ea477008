"""Declared, range-checked constructor parameters shared by the armait environments.

Each env lists its parameters once as :class:`Param` objects; the same list validates constructor arguments (a
``ValueError`` that names the parameter and the value), documents the env, and feeds the agentic planner's
tool-library card, so the three can never disagree.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Param:
    """One scalar constructor parameter.

    :param name: keyword argument name.
    :param default: default value (the paper's value where it gives one).
    :param unit: physical unit, or ``""`` for counts and flags.
    :param doc: one-line meaning, with the source of the default.
    :param low: smallest allowed value, or ``None``.
    :param high: largest allowed value, or ``None``.
    :param low_open: ``True`` when ``low`` itself is not allowed (a strictly positive quantity).
    :param integer: the value must be an integer.
    :param optional: ``None`` is allowed (the env derives the value).
    """

    name: str
    default: Any
    unit: str
    doc: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    integer: bool = False
    optional: bool = False

    def check(self, value: Any) -> None:
        """Raise ``ValueError`` naming this parameter when ``value`` is not allowed."""
        if value is None:
            if self.optional:
                return
            raise ValueError(f"{self.name} must be given, got None")
        if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
            raise ValueError(f"{self.name} must be a number, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f"{self.name} must be finite, got {value!r}")
        if self.integer and number != int(number):
            raise ValueError(f"{self.name} must be an integer, got {value!r}")
        if self.low is not None and (number <= self.low if self.low_open else number < self.low):
            relation = ">" if self.low_open else ">="
            raise ValueError(f"{self.name} must be {relation} {self.low:g}, got {value!r}")
        if self.high is not None and number > self.high:
            raise ValueError(f"{self.name} must be <= {self.high:g}, got {value!r}")

    def describe(self) -> str:
        """A one-line human description with the allowed range."""
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        bracket = "(" if self.low_open or self.low is None else "["
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} = {self.default!r}{unit}, range {bracket}{low}, {high}]: {self.doc}"


def check_params(params: Iterable[Param], values: Mapping[str, Any]) -> None:
    """Validate every declared parameter present in ``values``."""
    for param in params:
        if param.name in values:
            param.check(values[param.name])


def param_defaults(params: Iterable[Param]) -> dict[str, Any]:
    """The default value of every declared parameter."""
    return {param.name: param.default for param in params}


def check_keys(kind: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    """Raise ``ValueError`` naming the unknown keys of an options or instance mapping."""
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {kind} key(s) {unknown}; allowed: {sorted(allowed)}")


def instance_arrays(instance: Any, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The float64 arrays of an explicit instance mapping holding exactly ``keys``, each finite.

    Shapes and ranges are the env's to check; this is the part every env shares.

    :raises ValueError: naming the key and the problem.
    """
    if not isinstance(instance, Mapping):
        raise ValueError(f"instance must be a mapping with keys {list(keys)}, got {type(instance).__name__}")
    check_keys("instance", instance.keys(), keys)
    missing = [key for key in keys if key not in instance]
    if missing:
        raise ValueError(f"instance is missing key(s) {missing}; required: {list(keys)}")
    arrays = {}
    for key in keys:
        try:
            arrays[key] = np.array(instance[key], dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"instance[{key!r}] must be a numeric array: {error}") from None
        if not np.all(np.isfinite(arrays[key])):
            raise ValueError(f"instance[{key!r}] must be finite")
    return arrays
