"""The training configurations as data: the learned planners' recipes and the experiments' budgets.

Both live in one file, :data:`CONFIGURATION_FILE` (``armait/configuration.yml``), as the models live in
``armait_policies/architectures.yml``: :mod:`armait.recipes` builds its :class:`~armait.recipes.Recipe` table from it,
:mod:`armait.experiments.budgets` the budgets of ``armait reproduce``, and tests check the rl-zoo configs and the
agentic planner's training rules against it. :func:`load_configuration` reads the file and checks its layout;
:func:`typed` builds one frozen dataclass from one entry, checking every field against the dataclass's type hints.
A malformed file raises a ``ValueError`` that names the file, the entry and the field.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

CONFIGURATION_FILE = Path(__file__).with_name("configuration.yml")
#: The file's top-level sections (``templates`` only holds the YAML anchors the recipes merge).
SECTIONS = ("tgrpo", "templates", "recipes", "budgets")
#: What every recipe entry states: its case and the named architecture of its model.
RECIPE_KEYS = ("case", "architecture")

T = TypeVar("T")


@dataclass(frozen=True)
class Configuration:
    """The file's content, its layout checked (each entry's fields are checked where it is built, by :func:`typed`).

    :param source: the file's name, for the messages.
    :param tgrpo: profile -> the ``TGRPO`` keyword arguments of every recipe whose training case names it.
    :param recipes: recipe name -> its entry (the templates it merges already in).
    :param budgets: experiment -> scale -> the entry of that experiment's budget.
    """

    source: str
    tgrpo: Mapping[str, Mapping[str, Any]]
    recipes: Mapping[str, Mapping[str, Any]]
    budgets: Mapping[str, Mapping[str, Mapping[str, Any]]]


def _mapping(value: Any, where: str, what: str) -> dict[str, Any]:
    if not isinstance(value, dict) or not value or not all(isinstance(key, str) for key in value):
        raise ValueError(f"{where} must be a non-empty mapping of {what}, got {value!r}")
    # an alias shares one object between entries: each gets its own copy
    return copy.deepcopy(value)


@functools.cache
def load_configuration(path: Path = CONFIGURATION_FILE) -> Configuration:
    """Read the configuration file and check its layout (read once per path: the shipped file does not change).

    :param path: the file (default: the shipped :data:`CONFIGURATION_FILE`).
    :return: its sections.
    :raises ValueError: naming the file and the section or entry that is missing or malformed.
    """
    source = path.name
    content = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(content, dict) or set(content) != set(SECTIONS):
        found = sorted(content) if isinstance(content, dict) else type(content).__name__
        raise ValueError(f"{source} must be a mapping with the keys {', '.join(SECTIONS)}, got {found}")
    tgrpo = _mapping(content["tgrpo"], f"{source}: tgrpo", "profiles")
    for profile, arguments in tgrpo.items():
        _mapping(arguments, f"{source}: tgrpo.{profile}", "TGRPO keyword arguments")
    recipes = _mapping(content["recipes"], f"{source}: recipes", "recipe names")
    for name, entry in recipes.items():
        _mapping(entry, f"{source}: recipes.{name}", "recipe fields")
        for key in RECIPE_KEYS:
            if not isinstance(entry.get(key), str):
                raise ValueError(f"{source}: recipes.{name}.{key} must be a name, got {entry.get(key)!r}")
    budgets = _mapping(content["budgets"], f"{source}: budgets", "experiments")
    for experiment, scales in budgets.items():
        for scale, entry in _mapping(scales, f"{source}: budgets.{experiment}", "scales").items():
            _mapping(entry, f"{source}: budgets.{experiment}.{scale}", "budget fields")
    return Configuration(source=source, tgrpo=tgrpo, recipes=recipes, budgets=budgets)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _typed_value(value: Any, hint: Any, where: str) -> Any:
    """``value`` checked against the type hint ``hint`` (the types the recipes and budgets use), lists read as
    tuples where the hint is a tuple and integers as floats where it is a float (so that a budget records
    ``5.0`` whether the file says 5 or 5.0)."""
    origin, arguments = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in arguments:
            return None
        (inner,) = [argument for argument in arguments if argument is not type(None)]
        return _typed_value(value, inner, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if not _is_number(value) or not math.isfinite(value):
            raise ValueError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str) or not value.strip():
            raise ValueError(f"{where} must be a non-empty string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"{where} must be a list, got {value!r}")
        return tuple(_typed_value(item, arguments[0], f"{where}[{index}]") for index, item in enumerate(value))
    if origin in (dict, Mapping):
        if not isinstance(value, dict) or not all(isinstance(key, str) for key in value):
            raise ValueError(f"{where} must be a mapping of names, got {value!r}")
        return {key: _typed_value(item, arguments[1], f"{where}.{key}") for key, item in value.items()}
    raise TypeError(f"{where}: no reader for the type {hint!r}")


def typed(cls: type[T], entry: Mapping[str, Any], where: str, **given: Any) -> T:
    """Build the frozen dataclass ``cls`` from one entry of the file, every field checked against its type hint.

    :param cls: the dataclass (:class:`armait.recipes.Recipe`, a budget of :mod:`armait.experiments.budgets`).
    :param entry: the entry's fields.
    :param where: the entry's place in the file, for the messages (``configuration.yml: recipes.dc50``).
    :param given: fields the caller sets itself (the recipe's name, its whole ``policy_kwargs``); the entry may not
        set them.
    :return: the instance; the dataclass's own checks (``__post_init__``) run too.
    :raises ValueError: naming the field that is unknown, missing or of the wrong type.
    """
    hints = typing.get_type_hints(cls)
    fields = {field.name: field for field in dataclasses.fields(cls)}  # type: ignore[arg-type]
    settable = [name for name in fields if name not in given]
    for key in entry:
        if key not in settable:
            raise ValueError(f"{where}.{key} is not a field of {cls.__name__} (one of {', '.join(settable)})")
    for name in settable:
        field = fields[name]
        no_default = field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
        if no_default and name not in entry:
            raise ValueError(f"{where}.{name} is missing")
    values = {key: _typed_value(value, hints[key], f"{where}.{key}") for key, value in entry.items()}
    try:
        return cls(**given, **values)
    except ValueError as error:  # the dataclass's own checks, which know the field but not the place
        raise ValueError(f"{where}: {error}") from None
