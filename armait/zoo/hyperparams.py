"""Literal-only rl-zoo hyperparameter files: a safety check, a loader and an atomic writer.

rl-zoo3 passes the string values of ``policy_kwargs``, ``replay_buffer_class``, ``replay_buffer_kwargs``,
``monitor_kwargs`` and ``normalize`` to ``eval()``, and imports any dotted class path it finds under ``policy``,
``env_wrapper``, ``vec_env_wrapper``, ``callback`` and ``replay_buffer_class``. A YAML file written by a tool (the
agentic planner) must therefore hold plain literals only. :func:`check_literal` enforces that before rl-zoo sees the
file and names the offending key when it refuses.

What passes:

- values of type ``str``, ``int``, ``float``, ``bool``, ``None``, and lists, tuples and string-keyed mappings of them;
- in an eval()'d key, a string that is a Python literal or a ``dict(key=literal, ...)`` call of literals, such as
  ``"dict(n_layers=10, attention_ratio=0.7, net_arch=dict(pi=[64], vf=[64]))"``; names (``nn.ReLU``), attribute
  access, any other call and any operator except a leading sign are refused;
- in a class-path key, an SB3 policy alias (no dot) or a dotted path to a CamelCase name inside one of
  :data:`TRUSTED_PACKAGES`.

Every YAML file of the rl-zoo layer is read with :func:`load_yaml`, whose loader bounds aliases (count, expanded
size, depth) while it composes the document, before anything walks or prints the tree: a kilobyte of nested
aliases (a "billion laughs" file) would otherwise expand to billions of nodes in the literal check and in rl-zoo's
print of the hyperparameters.
"""

from __future__ import annotations

import ast
import os
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import yaml

from armait.outputs import atomic_write_bytes, plain

#: Keys whose string values rl-zoo3 passes to ``eval()`` (``ExperimentManager._preprocess_hyperparams``).
EVALUATED_KEYS = frozenset(
    {"policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs", "monitor_kwargs", "normalize"}
)

#: Keys whose dotted string values rl-zoo3 imports (``get_class_by_name``, ``get_wrapper_class``, callbacks).
CLASS_PATH_KEYS = frozenset({"policy", "env_wrapper", "vec_env_wrapper", "callback", "replay_buffer_class"})

#: Top-level packages a class path in a hyperparameter file may point into.
TRUSTED_PACKAGES = frozenset(
    {
        "stable_baselines3",
        "sb3_contrib",
        "rl_zoo3",
        "sb3_tgrpo",
        "armait_policies",
        "armait_envs",
        "gymnasium",
        "highway_env",
    }
)

_SCALAR_TYPES = (str, int, float, bool, type(None))

#: Most alias uses (``*name``) in one YAML file: a hand-written config merges a default section a few times.
MAX_YAML_ALIASES = 1_000
#: Most nodes of a YAML document with every alias expanded (a zoo config has a few hundred).
MAX_YAML_NODES = 100_000
#: Deepest nesting of a YAML document, aliases expanded (PyYAML's composer recurses once per level).
MAX_YAML_DEPTH = 64


class YamlBoundError(yaml.YAMLError, ValueError):
    """A YAML document beyond :data:`MAX_YAML_ALIASES`, :data:`MAX_YAML_NODES` or :data:`MAX_YAML_DEPTH`."""


class BoundedSafeLoader(yaml.SafeLoader):
    """PyYAML's safe loader with aliases and nesting bounded while the document is composed.

    Composing shares an aliased node instead of copying it, so an alias bomb costs nothing until something walks the
    tree; the expanded size is therefore counted on the composed graph (each node once, memoised) before a single
    value is constructed, and a recursive alias (``&a [*a]``) is refused as well.
    """

    def __init__(self, stream: str | bytes | IO) -> None:
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                raise YamlBoundError(f"more than {MAX_YAML_ALIASES:,} aliases (*name); write the values out")
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise YamlBoundError(f"nested deeper than {MAX_YAML_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node: yaml.Node) -> Any:
        _check_expansion(node)
        return super().construct_document(node)


def _check_expansion(root: yaml.Node) -> None:
    """Refuse a composed document whose aliases expand beyond :data:`MAX_YAML_NODES` nodes or :data:`MAX_YAML_DEPTH`
    levels, or that holds a recursive alias; O(distinct nodes), whatever the expansion."""
    expanded: dict[int, tuple[int, int]] = {}  # id(node) -> (nodes, height) of its expansion
    on_path: set[int] = set()

    def visit(node: yaml.Node, depth: int) -> tuple[int, int]:
        key = id(node)
        if key in on_path:
            raise YamlBoundError("holds a recursive alias (a node that contains itself)")
        if key not in expanded:
            on_path.add(key)
            if isinstance(node, yaml.MappingNode):
                children = [child for pair in node.value for child in pair]
            elif isinstance(node, yaml.SequenceNode):
                children = list(node.value)
            else:
                children = []
            nodes, height = 1, 0
            for child in children:
                child_nodes, child_height = visit(child, depth + 1)
                nodes, height = nodes + child_nodes, max(height, child_height + 1)
                if nodes > MAX_YAML_NODES:
                    raise YamlBoundError(
                        f"expands to more than {MAX_YAML_NODES:,} values through its aliases (*name); write a "
                        "smaller file"
                    )
            on_path.discard(key)
            expanded[key] = (nodes, height)
        nodes, height = expanded[key]
        if depth + height > MAX_YAML_DEPTH:
            raise YamlBoundError(f"nests deeper than {MAX_YAML_DEPTH} levels through its aliases (*name)")
        return nodes, height

    visit(root, 0)


def load_yaml(source: str | bytes | IO, where: str, loader: type[BoundedSafeLoader] = BoundedSafeLoader) -> Any:
    """One YAML document, read with bounded aliases and nesting, constructing no Python object.

    :param source: the text, or an open file.
    :param where: the file's name, for the error message.
    :param loader: :class:`BoundedSafeLoader` or a subclass of it.
    :return: the document (``None`` for an empty one).
    :raises ValueError: naming ``where`` for invalid YAML or a document beyond the bounds.
    """
    try:
        return yaml.load(source, Loader=loader)  # noqa: S506 - a SafeLoader subclass: constructs no Python object
    except yaml.YAMLError as error:
        reason = " ".join(str(error).split())  # PyYAML's marks span several lines
        raise ValueError(f"{where}: {reason}") from None


def _literal_value(node: ast.expr, where: str) -> Any:
    """Evaluate the AST of a literal or a ``dict(k=literal, ...)`` call; raise ``ValueError`` for anything else."""
    if isinstance(node, ast.Constant):
        if type(node.value) not in _SCALAR_TYPES:
            raise ValueError(f"{where}: {node.value!r} is not a plain literal")
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        if isinstance(node.operand, ast.Constant) and type(node.operand.value) in (int, float):
            return -node.operand.value if isinstance(node.op, ast.USub) else node.operand.value
        raise ValueError(f"{where}: only a number may carry a sign, got {ast.unparse(node)!r}")
    if isinstance(node, ast.List):
        return [_literal_value(item, where) for item in node.elts]
    if isinstance(node, ast.Tuple):
        return tuple(_literal_value(item, where) for item in node.elts)
    if isinstance(node, ast.Dict):
        if any(key is None for key in node.keys):
            raise ValueError(f"{where}: '**' unpacking is not a plain literal")
        mapping = {}
        for key_node, value_node in zip(node.keys, node.values, strict=True):
            key = _literal_value(key_node, where)
            if type(key) not in _SCALAR_TYPES:
                raise ValueError(f"{where}: dict key {ast.unparse(key_node)!r} must be a scalar literal")
            mapping[key] = _literal_value(value_node, f"{where}.{key}")
        return mapping
    if isinstance(node, ast.Call):
        if not (isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args):
            raise ValueError(f"{where}: calls {ast.unparse(node.func)!r}; only dict(key=literal, ...) is allowed")
        if any(keyword.arg is None for keyword in node.keywords):
            raise ValueError(f"{where}: '**' unpacking is not a plain literal")
        return {keyword.arg: _literal_value(keyword.value, f"{where}.{keyword.arg}") for keyword in node.keywords}
    raise ValueError(f"{where}: {ast.unparse(node)!r} is not a plain literal")


def parse_literal(text: str, where: str = "") -> Any:
    """The value of a string that rl-zoo would eval(), computed without eval().

    :param text: a Python literal or a ``dict(key=literal, ...)`` expression.
    :param where: the key path, for the error message.
    :return: the value ``eval(text)`` would give.
    :raises ValueError: naming ``where`` when ``text`` is anything else.
    """
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as error:
        raise ValueError(f"{where}: {text!r} is not a Python literal ({error.msg})") from None
    return _literal_value(tree.body, where)


def _check_class_path(path: str, where: str) -> None:
    if "." not in path:
        return  # an SB3 policy alias such as "MlpPolicy", resolved by the algorithm, never imported
    package, name = path.split(".", 1)[0], path.rsplit(".", 1)[1]
    if package not in TRUSTED_PACKAGES:
        raise ValueError(f"{where}: class path {path!r} is outside the trusted packages {sorted(TRUSTED_PACKAGES)}")
    if not name[:1].isupper():
        # rl-zoo calls what it imports; a lower-case name is a function or a module, never a policy or wrapper class
        raise ValueError(f"{where}: {path!r} does not name a class (CamelCase)")


def _check_class_paths(value: Any, where: str) -> None:
    """A class-path key holds a path, a ``{path: kwargs}`` mapping, or a list of either (rl-zoo wrapper syntax)."""
    if isinstance(value, str):
        _check_class_path(value, where)
    elif isinstance(value, Mapping):
        for path, kwargs in value.items():
            _check_class_path(str(path), where)
            _check_value(kwargs, f"{where}.{path}")
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_class_paths(item, f"{where}[{index}]")
    elif value is not None:
        raise ValueError(f"{where}: expected a class path, got {type(value).__name__} {value!r}")


def _check_value(value: Any, where: str) -> None:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{where}: mapping key {key!r} must be a string")
            key_where = f"{where}.{key}" if where else key
            if key in CLASS_PATH_KEYS:
                _check_class_paths(item, key_where)
            if key in EVALUATED_KEYS and isinstance(item, str):
                parse_literal(item, key_where)
            else:
                _check_value(item, key_where)
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_value(item, f"{where}[{index}]")
    elif type(value) not in _SCALAR_TYPES:
        raise ValueError(f"{where}: {type(value).__name__} {value!r} is not a plain literal")


def check_literal(config: Mapping, where: str = "") -> None:
    """Refuse a hyperparameter mapping that is not made of plain literals.

    The rules apply to the special keys at any depth, so the same check serves a whole file (env id -> section)
    and a single section.

    :param config: a whole hyperparameter file or one env's section.
    :param where: prefix for error messages (a file name or an env id).
    :raises ValueError: naming the dotted key path of the first value that is not a plain literal.
    """
    if not isinstance(config, Mapping):
        raise ValueError(f"{where or 'config'}: expected a mapping, got {type(config).__name__}")
    _check_value(config, where)


#: The key of a zoo section that names its MAIT architecture (``armait_policies/architectures.yml``).
ARCHITECTURE_KEY = "architecture"


def env_static_node_features(env_id: str) -> int | None:
    """The leading static node features of a registered env (its class's ``N_STATIC_NODE_FEATURES``), or None for
    an env that declares none (highway-env's)."""
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    from armait.zoo.registry import register_envs

    register_envs()
    entry_point = gym.spec(env_id).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    value = getattr(creator, "N_STATIC_NODE_FEATURES", None)
    return None if value is None else int(value)


def resolve_section(section: Mapping[str, Any], env_id: str, where: str = "") -> dict[str, Any]:
    """A zoo section as the algorithm is built from it: ``architecture: NAME`` becomes that architecture's
    ``MaitPolicy`` keywords under ``policy_kwargs``, and a ``MaitPolicy`` gets the env's static node features from
    the env itself, so the YAML holds neither as a copy (T-GRPO takes its horizon from the env too, so ``n_steps``
    may be left out). Keys the section's ``policy_kwargs`` set themselves (a ``--hyperparams`` override) win.

    :param section: the section as read (literal-only)
    :param env_id: its env id
    :param where: the file and section, for errors
    :raises ValueError: naming the known architectures, for an unknown one
    """
    from armait_policies.architectures import load_architecture_rules

    resolved = dict(section)
    name = resolved.pop(ARCHITECTURE_KEY, None)
    given = resolved.get("policy_kwargs") or {}
    policy_kwargs = parse_literal(given, f"{where}.policy_kwargs") if isinstance(given, str) else dict(given)
    if name is not None:
        try:
            policy_kwargs = {**load_architecture_rules().policy_kwargs(str(name)), **policy_kwargs}
        except ValueError as error:
            raise ValueError(f"{where}.{ARCHITECTURE_KEY}: {error}") from None
    if str(resolved.get("policy", "")).endswith("MaitPolicy") and "static_node_features" not in policy_kwargs:
        static = env_static_node_features(env_id)
        if static is not None:
            policy_kwargs["static_node_features"] = static
    if policy_kwargs:
        resolved["policy_kwargs"] = policy_kwargs
    return resolved


def load_hyperparams(path: str | os.PathLike) -> dict[str, Any]:
    """Read an rl-zoo YAML hyperparameter file and check it holds literals only.

    The values are returned exactly as written (a ``"dict(...)"`` string stays a string), so
    ``dump_hyperparams(p, load_hyperparams(p))`` preserves the file's meaning.

    :param path: the YAML file.
    :return: the mapping of env id (or ``default``/``atari``) to its section.
    :raises ValueError: when the file is not valid YAML within :func:`load_yaml`'s bounds, not a mapping, or holds a
        non-literal value.
    """
    path = Path(path)
    with path.open() as stream:
        config = load_yaml(stream, path.name)
    if config is None:
        config = {}
    check_literal(config, where=path.name)
    return config


def dump_hyperparams(path: str | os.PathLike, config: Mapping) -> None:
    """Write a literal-only hyperparameter mapping as YAML, atomically.

    The text goes to a temporary file in the target folder, is flushed to disk and then renamed over ``path``, so
    a reader (or a training run started meanwhile) sees either the old file or the new one, never a partial one.

    :param path: the YAML file to write; its folder is created if needed.
    :param config: the mapping to write; checked with :func:`check_literal` first.
    :raises ValueError: when ``config`` holds a non-literal value (nothing is written).
    """
    path = Path(path)
    check_literal(config, where=path.name)
    text = yaml.safe_dump(plain(config), sort_keys=False, default_flow_style=False)
    atomic_write_bytes(path, text.encode())
