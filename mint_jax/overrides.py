"""Dotted overrides of the frozen config dataclasses: `mint train ... --set optim.lr=1e-4`.

Every field of a preset (`mint_jax.configs.*`: `TokenizerTrainConfig` / `PolicyTrainConfig` and what they
nest: `OptimConfig`, `SDATConfig` / `ActionLayout`, `PolicyConfig` / `ContextConfig`, `DataConfig` /
`DatasetSpec`) is reachable by its dotted path; an integer picks an item of a tuple of configs:

    type of the field      example                                  accepted
    int                    steps=20000                              also 20_000
    float                  optim.lr=1e-4                            an int too
    bool                   data.shuffle=false                       true/false, yes/no, on/off, 1/0
    str                    name=my_run, policy.freeze=none          as written ('none' is a string here)
    X | None               tokenizer=none, data.streams=4           none / null is None, else an X
    tuple[int, ...]        policy.scales=1,2,4                      or [1,2,4], (1,2,4); `=` or `=[]`: empty
    nested tuples          sdat.layout.groups=[[pos,[0,1,2]],[rot,[3,4,5]]]   "quoted, items" keep commas
    Mapping                data.datasets.0.keys={"action": "action"}          a JSON object
    Literal['a', 'b']      (none in the presets: their choice fields are `str` checked by `__post_init__`,
                           whose error lists the choices)
    a tuple of configs     data.datasets.0.weight=2                 an item by its index

Values are parsed by the field's type annotation, never evaluated. `apply` rebuilds each config on a
changed path once, with all of its changes, so `__post_init__` validation runs on the result (and checks
that must see two fields, e.g. `data.horizon` with `sdat.horizon`, see both new values); its error comes
back naming the overrides involved. An unknown field is an error that lists the fields there and the
closest paths. The last override of one path wins. `Override.typed` carries an already typed value (an
alias flag such as `--batch-size 8` = `--set data.batch_size=8`: one code path for both).

    cfg = apply(preset, [Override.parse("optim.lr=1e-4"), Override.typed("data.batch_size", 8, "--batch-size")])
    changed(preset, cfg)   # [('data.batch_size', 8), ('optim.lr', 0.0001)]
    to_text(cfg.policy.scales)   # '[1,2,4]': the --set form of a value
"""

from __future__ import annotations

import collections.abc
import dataclasses
import difflib
import functools
import json
import types
import typing
from collections.abc import Iterable
from typing import Any, NamedTuple

from mint_jax.errors import ConfigError

NONE_WORDS = ("none", "null")
TRUE_WORDS = ("true", "yes", "on", "1")
FALSE_WORDS = ("false", "no", "off", "0")
_SEQUENCES = (tuple, list, collections.abc.Sequence)
_MAPPINGS = (dict, collections.abc.Mapping)


class Override(NamedTuple):
    """One override: `value` is command-line text parsed by the field's type (`text=True`) or a typed value."""

    path: str  # 'optim.lr', 'data.datasets.0.weight'
    value: Any
    label: str  # what the user wrote, for errors: "--set optim.lr=1e-4", "--batch-size 8"
    text: bool = True

    @staticmethod
    def parse(assignment: str) -> Override:
        """'path.to.field=value' (the text of one `--set`)."""
        key, eq, value = assignment.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"--set expects KEY=VALUE (e.g. optim.lr=1e-4), got '{assignment}'")
        return Override(key.strip(), value, f"--set {assignment}")

    @staticmethod
    def typed(path: str, value: Any, label: str | None = None) -> Override:
        return Override(path, value, label or f"{path}={to_text(value)}", text=False)


def apply(cfg, overrides: Iterable[Override]):
    """`cfg` with every override applied and every changed config re-validated (the input is not changed)."""
    tree: dict = {}
    for o in overrides:
        parts, tp = _resolve(cfg, o)
        value = _from_text(o.value, tp, o) if o.text else _check(o.value, tp, o)
        node = tree
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _Leaf(value, o)
    return _rebuild(cfg, tree) if tree else cfg


def apply_strings(cfg, assignments: Iterable[str]):
    """`apply` of `--set` texts."""
    return apply(cfg, [Override.parse(a) for a in assignments])


def flatten(cfg, prefix: str = "") -> dict[str, Any]:
    """{dotted path: value} of every leaf field (tuples of configs by index)."""
    out = {}
    for f in _fields(type(cfg)):
        v, path = getattr(cfg, f.name), prefix + f.name
        if dataclasses.is_dataclass(v):
            out.update(flatten(v, path + "."))
        elif isinstance(v, tuple) and v and all(dataclasses.is_dataclass(x) for x in v):
            for i, x in enumerate(v):
                out.update(flatten(x, f"{path}.{i}."))
        else:
            out[path] = v
    return out


_GONE = object()


def changed(before, after) -> list[tuple[str, Any]]:
    """(path, new value) of the leaves that differ, sorted by path; a leaf that is gone has value `_GONE`."""
    a, b = flatten(before), flatten(after)
    return [(p, b.get(p, _GONE)) for p in sorted(set(a) | set(b)) if a.get(p, _GONE) != b.get(p, _GONE)]


def describe(before, after, width: int = 60) -> str:
    """'steps=5, data.batch_size=8' (values in the --set form, long ones cut), or '' when nothing changed."""
    items = []
    for path, v in changed(before, after):
        t = "(removed)" if v is _GONE else to_text(v)
        items.append(f"{path}={t if len(t) <= width else t[: width - 3] + '...'}")
    return ", ".join(items)


def to_text(value, _item: bool = False) -> str:
    """A value in the `--set` form (`apply` of it gives the value back)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return "[" + ",".join(to_text(v, True) for v in value) + "]"
    if isinstance(value, collections.abc.Mapping):
        return json.dumps(dict(value))
    if isinstance(value, str):
        plain = value and value == value.strip() and not any(c in value for c in "[](),\"'")
        return value if plain or not _item else (f"'{value}'" if '"' in value else f'"{value}"')
    return repr(value)


# ------------------------------------------------------------------------------ paths
class _Leaf(NamedTuple):
    value: Any
    override: Override


@functools.cache
def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _resolve(cfg, o: Override) -> tuple[tuple, Any]:
    """The path's parts (field names, int indices) and the type annotation of its leaf."""
    names = o.path.split(".")
    if not all(names):
        raise ConfigError(f"{o.label}: '{o.path}' is not a dotted path (e.g. optim.lr)")
    obj, tp, parts = cfg, type(cfg), []
    for i, name in enumerate(names):
        here = ".".join(names[:i])
        if dataclasses.is_dataclass(obj):
            fields = [f.name for f in _fields(type(obj))]
            if name not in fields:
                raise ConfigError(_unknown(o, cfg, obj, here, name, fields))
            tp, obj = _hints(type(obj))[name], getattr(obj, name)
            parts.append(name)
        elif isinstance(obj, tuple) and obj and all(dataclasses.is_dataclass(x) for x in obj):
            if not (name.isdigit() and int(name) < len(obj)):
                raise ConfigError(
                    f"{o.label}: {here} holds {len(obj)} {type(obj[0]).__name__}s: index it by "
                    f"0..{len(obj) - 1}, got '{name}'"
                )
            obj, tp = obj[int(name)], type(obj[int(name)])
            parts.append(int(name))
        else:
            raise ConfigError(
                f"{o.label}: {here} is a value of type {_type_name(tp)}, not a config: it has no field '{name}'"
            )
    if dataclasses.is_dataclass(obj):
        raise ConfigError(
            f"{o.label}: {o.path} is a config ({type(obj).__name__}): set its fields one by one, "
            f"e.g. {o.path}.{_fields(type(obj))[0].name}=..."
        )
    if isinstance(obj, tuple) and obj and all(dataclasses.is_dataclass(x) for x in obj):
        raise ConfigError(
            f"{o.label}: {o.path} is a tuple of {type(obj[0]).__name__} configs: set the fields of "
            f"one item, e.g. {o.path}.0.{_fields(type(obj[0]))[0].name}=..."
        )
    return tuple(parts), tp


def _unknown(o: Override, root, obj, here: str, name: str, fields: list[str]) -> str:
    prefix = here + "." if here else ""
    leaves = list(flatten(root))
    hint = [prefix + c for c in difflib.get_close_matches(name, fields, n=2, cutoff=0.6)]
    hint += [p for p in leaves if p.rsplit(".", 1)[-1] == name]  # the name one level off: lr -> optim.lr
    hint = list(dict.fromkeys(hint or difflib.get_close_matches(o.path, leaves, n=2, cutoff=0.8)))[:3]
    where = f"{here} ({type(obj).__name__})" if here else type(obj).__name__
    msg = f"{o.label}: unknown field '{prefix}{name}': {where} has fields {', '.join(fields)}"
    return msg + (f"; did you mean {' or '.join(repr(h) for h in hint)}?" if hint else "")


def _rebuild(obj, tree: dict):
    """`obj` with the changes in `tree` ({part: subtree or _Leaf}), each config re-built (and so re-validated)."""
    new = {k: v.value if isinstance(v, _Leaf) else _rebuild(_get(obj, k), v) for k, v in tree.items()}
    if isinstance(obj, tuple):
        return tuple(new.get(i, x) for i, x in enumerate(obj))
    try:
        return dataclasses.replace(obj, **new)
    except (ConfigError, TypeError, ValueError) as e:
        labels = ", ".join(dict.fromkeys(leaf.override.label for leaf in _leaves(tree)))
        raise ConfigError(f"{labels}: {e}") from e


def _get(obj, part):
    return obj[part] if isinstance(part, int) else getattr(obj, part)


def _leaves(tree: dict):
    for v in tree.values():
        yield from ([v] if isinstance(v, _Leaf) else _leaves(v))


# ------------------------------------------------------------------------------ values
class _Bad(Exception):
    """A value that does not fit a type (turned into a ConfigError naming the path)."""


def _from_text(text: str, tp, o: Override) -> Any:
    try:
        return _parse(text, tp)
    except _Bad as e:
        raise ConfigError(
            f"{o.label}: {o.path} expects {_type_name(tp)}, got '{text}'" + (f" ({e})" if str(e) else "")
        ) from None


def _parse(text, tp) -> Any:
    """Command-line text (or, inside a sequence, its nested items: lists of strings) as a value of type `tp`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return text
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and isinstance(text, str) and text.strip().lower() in NONE_WORDS:
            return None
        why = []
        for a in (a for a in args if a is not type(None)):
            try:
                return _parse(text, a)
            except _Bad as e:
                why += [str(e)] if str(e) else []
        raise _Bad("; ".join(why))
    if origin is typing.Literal:
        for c in args:
            try:
                if _parse(text, type(c)) == c:
                    return c
            except _Bad:
                pass
        raise _Bad(f"one of {', '.join(to_text(c) for c in args)}")
    if origin in _SEQUENCES or tp in (tuple, list):
        items = _items(text) if isinstance(text, str) else text
        return _sequence(items, origin or tp, args, _parse)
    if origin in _MAPPINGS or tp in (dict, collections.abc.Mapping):
        return _mapping(text, args)
    if not isinstance(text, str):
        raise _Bad("a list where a single value belongs")
    if tp is bool:
        word = text.strip().lower()
        if word in TRUE_WORDS + FALSE_WORDS:
            return word in TRUE_WORDS
        raise _Bad("true or false")
    if tp is int:
        try:
            return int(text.strip())
        except ValueError:
            raise _Bad() from None
    if tp is float:
        try:
            return float(text.strip())
        except ValueError:
            raise _Bad() from None
    if tp is str:
        return text
    raise _Bad("this type cannot be set from the command line")


def _sequence(items, origin, args, convert):
    """`items` (a list) as a tuple / list of the element types `args`, each item through `convert`."""
    if isinstance(items, str):
        raise _Bad("a single value where a list belongs")
    if (len(args) == 2 and args[1] is Ellipsis) or not args:
        elem = [args[0] if args else Any] * len(items)
    elif origin is tuple:
        if len(items) != len(args):
            raise _Bad(f"{len(args)} items, got {len(items)}")
        elem = list(args)
    else:
        elem = [args[0]] * len(items)
    out = [convert(x, t) for x, t in zip(items, elem)]
    return tuple(out) if origin is not list else out


def _mapping(text, args):
    try:
        d = json.loads(text) if isinstance(text, str) else None
    except json.JSONDecodeError as e:
        raise _Bad(f"a JSON object: {e}") from None
    if not isinstance(d, dict):
        raise _Bad('a JSON object, e.g. {"action": "action"}')
    kt, vt = args if args else (Any, Any)
    return {_check_plain(k, kt): _check_plain(v, vt) for k, v in d.items()}


def _check_plain(v, tp):
    try:
        return _typed(v, tp)
    except _Bad:
        raise _Bad(f"{v!r} is not a {_type_name(tp)}") from None


def _items(text: str):
    """'1,2,4' / '[1,2,4]' / '[[a,[0,1]],[b,[2]]]' -> nested lists of stripped atoms (quotes keep commas)."""
    tokens = _tokens(text)
    if not tokens:
        return []
    if tokens[0] not in ("[", "(") or _closing(tokens, 0) != len(tokens) - 1:
        tokens = ["["] + tokens + ["]"]
    return _group(tokens, 0)[0]


def _tokens(text: str) -> list:
    out, i, atom = [], 0, ""
    while i < len(text):
        c = text[i]
        if c in "\"'":
            j = text.find(c, i + 1)
            if j < 0:
                raise _Bad(f"unclosed quote {c}")
            out.append(_Quoted(text[i + 1 : j]))
            i = j + 1
            continue
        if c in "[](),":
            if atom.strip():
                out.append(atom.strip())
            atom = ""
            out.append(c)
        else:
            atom += c
        i += 1
    if atom.strip():
        out.append(atom.strip())
    return out


class _Quoted(str):
    """A quoted atom: a string token, never a bracket or comma."""


def _closing(tokens, i) -> int:
    depth = 0
    for j in range(i, len(tokens)):
        t = tokens[j]
        if not isinstance(t, _Quoted):
            depth += (t in "[(") - (t in "])")
            if depth == 0:
                return j
    raise _Bad("unbalanced brackets")


def _group(tokens, i):
    """The bracketed group opening at tokens[i] as a list, and the index after it."""
    out, i, want_item = [], i + 1, True
    while i < len(tokens):
        t = tokens[i]
        if not isinstance(t, _Quoted) and t in "])":
            if want_item and out:
                raise _Bad("an empty item")
            return out, i + 1
        if not isinstance(t, _Quoted) and t == ",":
            if want_item:
                raise _Bad("an empty item")
            want_item = True
            i += 1
            continue
        if not want_item:
            raise _Bad("a missing comma")
        if not isinstance(t, _Quoted) and t in "[(":
            item, i = _group(tokens, i)
        else:
            item, i = str(t), i + 1
        out.append(item)
        want_item = False
    raise _Bad("unbalanced brackets")


def _check(value, tp, o: Override) -> Any:
    try:
        return _typed(value, tp)
    except _Bad as e:
        raise ConfigError(
            f"{o.label}: {o.path} expects {_type_name(tp)}, got {value!r}" + (f" ({e})" if str(e) else "")
        ) from None


def _typed(value, tp) -> Any:
    """A typed value checked against `tp` (lists become tuples where a tuple belongs, ints floats)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        why = []
        for a in (a for a in args if a is not type(None)):
            try:
                return _typed(value, a)
            except _Bad as e:
                why += [str(e)] if str(e) else []
        raise _Bad("; ".join(why))
    if origin is typing.Literal:
        if value in args and type(value) in {type(a) for a in args}:
            return value
        raise _Bad(f"one of {', '.join(to_text(c) for c in args)}")
    if origin in _SEQUENCES or tp in (tuple, list):
        if not isinstance(value, (tuple, list)):
            raise _Bad()
        return _sequence(list(value), origin or tp, args, _typed)
    if origin in _MAPPINGS or tp in (dict, collections.abc.Mapping):
        if not isinstance(value, collections.abc.Mapping):
            raise _Bad()
        kt, vt = args if args else (Any, Any)
        return {_typed(k, kt): _typed(v, vt) for k, v in value.items()}
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(tp, type) and isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
        return value
    raise _Bad()


def _type_name(tp) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " | ".join("None" if a is type(None) else _type_name(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(to_text(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join('...' if a is Ellipsis else _type_name(a) for a in args)}]" if args else name
    return getattr(tp, "__name__", str(tp))
