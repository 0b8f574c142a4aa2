"""``KEY=VALUE`` overrides of gcr's dataclass configs: one parser for ``--set``, spec ``set = [...]`` and
the ``--*-option`` flags.

``--set section.field=value`` reaches any field; the text is converted to the type the dataclass
annotates (so ``--set env.realtime=yes`` is a bool and a typo is caught here, with the valid names,
rather than deep inside a role process):

* ``bool``: true/false, yes/no, on/off, 1/0; ``int``; ``float`` (an integer stays an ``int``, as JSON
  has it: recorded experiment cells hash their settings, and ``omega1=0`` must keep its hash);
* ``str``: the text as it is (a JSON string in quotes is unquoted); ``X | None``: ``none`` / ``null``;
* tuples and lists: ``a,b,c`` or a JSON list; ``dict`` fields: a JSON object, or one key at a time
  with ``section.field.key=value`` (e.g. ``runtime.threads.learner=2``); a whole section: a JSON object;
* fields without a usable annotation, and the values of free-form option dicts: JSON, else the text.

Dict fields that stand for another dataclass (``sac``: overrides of ``SACConfig``) are typed and
checked against that dataclass.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import math
import sys
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

from gcr.errors import GcrError

_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")
_NONE = ("none", "null")


def split_pair(pair: str, flag: str = "--set", example: str = "sac.num_critics=2") -> tuple[str, str]:
    """``KEY=VALUE`` → (key, value text); the value may itself hold ``=``."""
    key, sep, value = str(pair).partition("=")
    if not sep or not key.strip():
        raise GcrError(f"{flag} {pair!r}: expected KEY=VALUE, e.g. {flag} {example}")
    return key.strip(), value


def json_or_text(text: str) -> Any:
    """An untyped value: JSON (numbers, true/false/null, lists, objects), else the text itself."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_options(pairs: Iterable[str] | None, flag: str) -> dict:
    """``KEY=VALUE`` keywords for a plug-in (``--goal-option``): free-form, so values are JSON, else text."""
    out = {}
    for pair in pairs or []:
        key, text = split_pair(pair, flag, "threshold=0.5")
        out[key] = json_or_text(text)
    return out


def apply_overrides(
    config, pairs: Iterable[str] | None, flag: str = "--set", typed_dicts: dict[str, Callable[[], type]] | None = None
):
    """Set ``section.field=value`` (or top-level ``field=value``) pairs on the dataclass ``config``, in order.

    ``typed_dicts`` maps the dotted path of a dict field to a function returning the dataclass its
    keys are fields of (imported only when such a key is set). Returns ``config``.
    """
    for pair in pairs or []:
        key, text = split_pair(pair, flag)
        parts = key.split(".")
        if any(not p.strip() for p in parts):
            raise GcrError(f"{flag} {pair!r}: {key!r} has an empty name; use SECTION.FIELD=VALUE")
        _Assign(pair, flag, typed_dicts or {}).set(config, type(config), [p.strip() for p in parts], text, "")
    return config


class _Assign:
    """One pair's assignment: walks the dotted key through dataclasses and dicts, names what went wrong."""

    def __init__(self, pair: str, flag: str, typed_dicts: dict[str, Callable[[], type]]):
        self.pair, self.flag, self.typed_dicts = pair, flag, typed_dicts

    def fail(self, why: str) -> GcrError:
        return GcrError(f"{self.flag} {self.pair!r}: {why}")

    def set(self, node, schema: type | None, parts: list[str], text: str, prefix: str) -> None:
        """Set ``parts`` under ``node`` (a dataclass instance, or a dict whose keys are ``schema``'s fields,
        or a free dict when ``schema`` is None)."""
        name, rest = parts[0], parts[1:]
        path = prefix + name
        tp: Any = Any
        if schema is not None:
            hints = _hints(schema)
            if name not in hints:
                raise self.fail(self.unknown(name, schema, prefix))
            tp = hints[name]
        is_object = dataclasses.is_dataclass(node) and not isinstance(node, type)
        current = getattr(node, name) if is_object else node.get(name)
        sub = self.typed_dicts.get(path)
        sub_schema = sub() if sub else _dataclass_in(tp)
        if not rest and type(None) in typing.get_args(tp) and text.strip().lower() in _NONE:
            value = None  # an optional field (a section-like one too) switched off
        elif dataclasses.is_dataclass(current) and not isinstance(current, type):
            if rest:
                self.set(current, type(current), rest, text, path + ".")
            else:  # a whole section from a JSON object, field by field (typed, checked)
                for k, v in self.json_object(text, path).items():
                    self.set(current, type(current), [k], _as_text(v), path + ".")
            return
        elif rest or sub_schema is not None:
            if rest and not (sub_schema is not None or _is_dict(tp) or isinstance(current, dict)):
                raise self.fail(
                    f"{path} is {_type_name(tp)}, not a section: it has no {rest[0]!r}; use {self.flag} {path}=VALUE"
                )
            merged = dict(current) if isinstance(current, dict) else {}
            if rest:
                self.set(merged, sub_schema, rest, text, path + ".")
            elif sub is not None:  # e.g. sac={"num_critics": 2}: merged into the overrides, key by key
                for k, v in self.json_object(text, path).items():
                    self.set(merged, sub_schema, [k], _as_text(v), path + ".")
            else:  # a dataclass-typed field of a typed dict (sac.shaping={...}): replaced, its keys checked
                merged = {}
                for k, v in self.json_object(text, path).items():
                    self.set(merged, sub_schema, [k], _as_text(v), path + ".")
            value = merged
            # an optional dataclass field that was None: built from the keys set
            if is_object and sub is None and sub_schema is not None and not isinstance(current, dict):
                try:
                    value = sub_schema(**merged)
                except TypeError as e:
                    raise self.fail(f"{path}: {e}") from None
        else:
            value = self.convert(text, tp, path)
        if is_object:
            setattr(node, name, value)
        else:
            node[name] = value

    def unknown(self, name: str, schema: type, prefix: str) -> str:
        fields = list(_hints(schema))
        close = difflib.get_close_matches(name, fields, n=1)
        hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
        if prefix:
            return f"{prefix[:-1]} has no field {name!r}{hint}; its fields: {', '.join(fields)}"
        sections = [f for f, t in _hints(schema).items() if _dataclass_in(t) is not None or f in self.typed_dicts]
        plain = [f for f in fields if f not in sections]
        return (
            f"{schema.__name__} has no section or field {name!r}{hint}; sections (SECTION.FIELD=VALUE): "
            f"{', '.join(sections)}; top-level fields: {', '.join(plain)}"
        )

    def json_object(self, text: str, path: str) -> dict:
        try:
            value = json.loads(text)
        except ValueError:
            value = None
        if not isinstance(value, dict):
            raise self.fail(
                f"{path} takes a JSON object, e.g. {self.flag} '{path}={{\"key\": 1}}' (or set one key "
                f"with {path}.KEY=VALUE), got {text!r}"
            )
        return value

    def convert(self, text: str, tp: Any, path: str) -> Any:
        try:
            return _convert(text, tp)
        except (ValueError, TypeError) as e:  # only our own reasons are worth showing, not int()'s or json's
            detail = f" ({e})" if isinstance(e, _Bad) and str(e) else ""
            raise self.fail(f"{path} takes {_type_name(tp)}, got {text!r}{detail}") from None


class _Bad(ValueError):
    """A value that is not of the field's type, with a reason worth showing."""


def _convert(text: str, tp: Any) -> Any:
    """``text`` as a value of type ``tp``; ValueError (with a reason, or none) when it is not one."""
    s = text.strip()
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any or tp is object:
        return json_or_text(text)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and s.lower() in _NONE:
            return None
        others = [a for a in args if a is not type(None)]
        for a in others:
            try:
                return _convert(text, a)
            except (ValueError, TypeError):
                continue
        raise ValueError("")
    if tp is type(None):
        if s.lower() in _NONE:
            return None
        raise ValueError("")
    if origin is typing.Literal:
        for a in args:
            if str(a) == s:
                return a
        raise _Bad(f"one of {', '.join(map(str, args))}")
    if tp is bool:
        if s.lower() in _TRUE:
            return True
        if s.lower() in _FALSE:
            return False
        raise ValueError("")  # the type's name lists the spellings
    if tp is int:
        return int(s)
    if tp is float:
        try:
            return int(s)  # an int is a float (numeric tower) and stays one, as JSON had it: hashes depend on it
        except ValueError:
            value = float(s)
        if not math.isfinite(value):
            raise _Bad("a finite number: config.json is JSON")
        return value
    if tp is str:
        if len(s) >= 2 and s[0] == s[-1] == '"':
            value = json.loads(s)
            if isinstance(value, str):
                return value
        return text
    if tp in (tuple, list) or origin in (tuple, list):
        items = _items(s)
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(items) != len(args):
                raise _Bad(f"{len(args)} values, comma-separated")
            return tuple(_convert(_as_text(x), a) for x, a in zip(items, args))
        elem = args[0] if args else Any
        values = [_convert(_as_text(x), elem) for x in items]
        return values if (origin or tp) is list else tuple(values)
    if _is_dict(tp):
        value = json.loads(s)
        if not isinstance(value, dict):
            raise _Bad('a JSON object, e.g. {"key": 1}')
        return value
    return json_or_text(text)


def _items(s: str) -> list:
    if s.startswith("["):
        value = json.loads(s)
        if not isinstance(value, list):
            raise _Bad("a JSON list or comma-separated values")
        return value
    if s in ("", "()"):
        return []
    return [x.strip() for x in s.split(",")]


def _as_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _is_dict(tp: Any) -> bool:
    """``dict``, ``dict[K, V]``, also inside ``X | None``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(_is_dict(a) for a in typing.get_args(tp))
    return tp is dict or typing.get_origin(tp) is dict


def _dataclass_in(tp: Any) -> type | None:
    """The dataclass ``tp`` names (also inside ``X | None``), else None."""
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return tp
    for a in typing.get_args(tp):
        if dataclasses.is_dataclass(a) and isinstance(a, type):
            return a
    return None


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """Field name → resolved annotation (the modules use ``from __future__ import annotations``)."""
    if cls not in _HINTS:
        unresolved = (NameError, AttributeError, TypeError, SyntaxError)
        try:
            resolved = typing.get_type_hints(cls)
        except unresolved:  # one annotation does not resolve: resolve field by field, that one goes untyped
            resolved = {}
            module = vars(sys.modules.get(cls.__module__, types.ModuleType("_")))
            for f in dataclasses.fields(cls):
                with contextlib.suppress(*unresolved):
                    resolved[f.name] = eval(f.type, module) if isinstance(f.type, str) else f.type
        _HINTS[cls] = {f.name: resolved.get(f.name, Any) for f in dataclasses.fields(cls)}
    return _HINTS[cls]


def _type_name(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return "any JSON value"
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" or none" if type(None) in args else "")
    if tp is bool:
        return "a bool (true/false, yes/no, on/off, 1/0)"
    if tp in (int, float, str):
        return {"int": "an int", "float": "a float", "str": "a string"}[tp.__name__]
    if tp in (tuple, list) or origin in (tuple, list):
        elem = args[0] if args else Any
        return f"a comma-separated list of {_type_name(elem).removeprefix('a ').removeprefix('an ')}s"
    if _is_dict(tp):
        return "a JSON object"
    if origin is typing.Literal:
        return "one of " + ", ".join(map(str, args))
    return getattr(tp, "__name__", str(tp))
