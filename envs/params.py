"""Declared, range-checked constructor parameters shared by the armait environments.

Each env lists its parameters once as :class:`Param` objects; the same list validates constructor arguments (a
``ValueError`` that names the parameter and the value), documents the env, and feeds the agentic planner's
tool-library card, so the three can never disagree.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

# Upper bounds of the env counts. Each env's arrays grow with them (token rows, masks, task traces, per-step distance
# matrices), so a count above its bound is refused by ``Param.check`` with a ValueError naming it before anything is
# allocated, instead of a failed multi-terabyte allocation. docs/envs.md and docs/mec.md list them.
MAX_DEVICES = 100_000
"""Most IoT devices (``n_devices``, ``max_devices``) of a data-collection env."""
MAX_UAVS = 100
"""Most UAVs (``n_uavs``) of either env; with :data:`MAX_DEVICES` a parallel mask has at most 1e7 cells."""
MAX_UES = 10_000
"""Most UEs (``n_ues``, ``max_ues``) of an MEC env."""
MAX_SLOTS = 1_000
"""Most slots (``n_slots``) of an MEC episode; with :data:`MAX_UES` a task trace has at most 1e7 cells."""
MAX_VEC_ENVS = 65_536
"""Most sub-envs of one ``armait_envs.batched.DataCollectionVecEnv``."""
MAX_VEC_CELLS = 2**24
"""Most ``n_envs x max_devices`` cells of one ``DataCollectionVecEnv`` (about 2 GB of state and temporaries)."""

#: numpy dtype kinds an instance array may have: integers, floats, and object arrays of Python numbers.
_NUMERIC_KINDS = frozenset("iufO")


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


def resolve_params(
    owner: str, params: Iterable[Param], values: Mapping[str, Any], extra: Iterable[str] = ()
) -> dict[str, Any]:
    """An env's configuration: the declared defaults overridden by ``values``, every parameter validated. Both armait
    envs build their ``config`` through it.

    :param owner: the env class's name, for the error message.
    :param params: the env's declared parameters (its ``PARAMS``).
    :param values: the constructor's keyword arguments.
    :param extra: non-numeric arguments the env checks itself (e.g. the MEC env's ``matching``).
    :raises ValueError: naming an unknown parameter, or the parameter and the value that is not allowed.
    """
    params = tuple(params)
    unknown = sorted(set(values) - {param.name for param in params} - set(extra))
    if unknown:
        raise ValueError(f"unknown {owner} parameter(s) {unknown}")
    config = {**param_defaults(params), **values}
    check_params(params, config)
    return config


def check_keys(kind: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    """Raise ``ValueError`` naming the unknown keys of an options or instance mapping."""
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {kind} key(s) {unknown}; allowed: {sorted(allowed)}")


def real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array of finite real numbers.

    :param value: an array or a nested sequence of numbers
    :param name: how the error names the value (``instance['data_mb']``, ``action``)
    :raises ValueError: naming ``name``, for complex, boolean, text or non-finite entries or a ragged nesting
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nesting
        raise ValueError(f"{name} must be a numeric array: {error}") from None
    # Casting to float64 would silently drop an imaginary part or parse strings and booleans as numbers.
    if raw.dtype.kind == "c":
        raise ValueError(f"{name} must be real, got complex dtype {raw.dtype}")
    if raw.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(f"{name} must be a numeric array, got dtype {raw.dtype}")
    # A sequence that mixes booleans with numbers is already cast to numbers (``[True, 2.0]`` is ``[1.0, 2.0]``), so
    # its elements are looked at as they were given.
    elements = raw if raw.dtype.kind == "O" or isinstance(value, np.ndarray) else np.asarray(value, dtype=object)
    if elements.dtype.kind == "O":
        for element in elements.reshape(-1):  # not .flat, which stops at 32 dimensions
            if isinstance(element, (bool, np.bool_)) or not isinstance(element, numbers.Real):
                raise ValueError(f"{name} must hold real numbers only, got {element!r}")
    try:
        array = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as error:  # an integer beyond float64's range overflows
        raise ValueError(f"{name} must be a numeric array: {error}") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def instance_arrays(instance: Any, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The float64 arrays of an explicit instance mapping holding exactly ``keys``, each finite (:func:`real_array`).

    Shapes and ranges are the env's to check; this is the part every env shares.

    :raises ValueError: naming the key and the problem.
    """
    if not isinstance(instance, Mapping):
        raise ValueError(f"instance must be a mapping with keys {list(keys)}, got {type(instance).__name__}")
    check_keys("instance", instance.keys(), keys)
    missing = [key for key in keys if key not in instance]
    if missing:
        raise ValueError(f"instance is missing key(s) {missing}; required: {list(keys)}")
    return {key: real_array(instance[key], f"instance[{key!r}]") for key in keys}
