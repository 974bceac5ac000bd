"""What a user's bad YAML (a task file, a scenario, an --override, a hardware config) is told.

`yaml_load_typed` reports an unknown key without its section, a value of the wrong type as
"could not convert string to float: 'fast'" or not at all (a scalar where a list belongs raises
a bare TypeError). Given the schema and the text that failed, `yaml_error_line` walks the text's
YAML against the schema's dataclasses and names the first field that does not fit, its section,
and what is accepted there, in one line. `load_typed` runs the same walk before loading, for
what `yaml_load_typed` reads without a word (a scalar where a choice of mappings belongs becomes
the first variant with that scalar as its first field).
"""

# No `from __future__ import annotations` here: the walk reads the schemas' real field types.
import dataclasses
import types
import typing
from dataclasses import dataclass

import yaml
from pydrake.common.yaml import yaml_load_typed

#: What loading a user's bad YAML raises: Drake's schema errors, PyYAML's syntax errors (a
#: missing bracket in a file or an --override), the TypeError / AssertionError yaml_load_typed's
#: merge raises for a scalar where a list or a mapping belongs, and OSError / UnicodeDecodeError
#: (a ValueError) for a file that cannot be read as text.
YAML_ERRORS = (RuntimeError, ValueError, TypeError, AssertionError, OSError, yaml.YAMLError)


class SchemaMismatch(ValueError):
    """A field of the YAML text that its schema does not accept (schema_problem's line)."""


def load_typed(schema: type, text: str, defaults: object | None = None) -> object:
    """yaml_load_typed of the YAML `text` (over `defaults`, if given), refusing first with
    SchemaMismatch what schema_problem finds in it."""
    problem = schema_problem(schema, text)
    if problem:
        raise SchemaMismatch(problem)
    if defaults is None:
        return yaml_load_typed(schema=schema, data=text)
    return yaml_load_typed(schema=schema, data=text, defaults=defaults)


def yaml_error_line(
    error: BaseException, schema: type | None = None, text: str | None = None, prefix: str = ""
) -> str:
    """A YAML load error as one line: a syntax error's problem and where; given the `schema`
    and the YAML `text` that was loaded, the first field that does not fit it (`prefix` before
    its dotted path) and what is accepted there; else the error's first line."""
    mark = getattr(error, "problem_mark", None)
    if isinstance(error, yaml.MarkedYAMLError) and mark is not None:
        return f"YAML syntax: {error.problem} at line {mark.line + 1}, column {mark.column + 1}"
    if schema is not None and text is not None:
        found = schema_problem(schema, text, prefix)
        if found:
            return found
    message = str(error).strip()
    return message.splitlines()[0] if message else type(error).__name__


def schema_problem(schema: type, text: str, prefix: str = "") -> str | None:
    """'<path>: <what is wrong>; accepted: <what fits>' for the first field of the YAML `text`
    that the dataclass `schema` does not accept; None if all fit (or the text is not YAML)."""
    try:
        data = yaml.load(text, Loader=_TagTolerantLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError:
        return None
    if data is None:
        return None
    return _check(schema, data, prefix.rstrip("."))


@dataclass
class _Tagged:
    """A `!Tag value` node of YAML text, kept so that the tag can choose a union's variant."""

    tag: str
    value: object


class _TagTolerantLoader(yaml.SafeLoader):
    """PyYAML's safe loader that reads any `!Tag` node as _Tagged instead of refusing it."""


def _construct_tagged(loader: yaml.SafeLoader, tag: str, node: yaml.Node) -> _Tagged:
    if isinstance(node, yaml.MappingNode):
        return _Tagged(tag, loader.construct_mapping(node, deep=True))
    if isinstance(node, yaml.SequenceNode):
        return _Tagged(tag, loader.construct_sequence(node, deep=True))
    return _Tagged(tag, loader.construct_scalar(node))


_TagTolerantLoader.add_multi_constructor("!", _construct_tagged)

_PLURALS = {float: "numbers", int: "integers", str: "strings", bool: "true/false values"}


def _is_dataclass_type(hint: object) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _drake_fields(hint: object) -> dict[str, object] | None:
    """The fields of one of Drake's config structs (MultibodyPlantConfig, ...) by name, with
    their types; None for any other type."""
    fields = getattr(hint, "__fields__", None) if isinstance(hint, type) else None
    if not isinstance(fields, tuple) or _is_dataclass_type(hint):
        return None
    return {f.name: f.type for f in fields}


def _describe(hint: object) -> str:
    """What a value of the field type `hint` may be, in words."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if len(options) > 1 and all(_is_dataclass_type(a) for a in options):
            words = "one of " + ", ".join(f"!{a.__name__} {{...}}" for a in options)
        else:
            words = " or ".join(_describe(a) for a in options)
        return f"{words} or null" if type(None) in args else words
    if origin is list:
        item = args[0] if args else None
        kind = _PLURALS.get(item, "mappings" if _is_dataclass_type(item) else "values")
        return f"a list of {kind}"
    if origin is dict:
        return "a mapping"
    if _is_dataclass_type(hint):
        return "a mapping of " + ", ".join(f.name for f in dataclasses.fields(hint))
    drake = _drake_fields(hint)
    if drake is not None:
        return "a mapping of " + ", ".join(drake)
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, "a value"
    )


def _fits_scalar(hint: object, value: object) -> bool:
    # yaml_load_typed converts a string to a number where one belongs (YAML 1.1 reads `1e-3`,
    # without a dot, as a string), so only what float()/int() refuse is wrong there.
    if hint is bool:
        return isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if isinstance(value, bool):
        return False
    cast = float if hint is float else int
    try:
        cast(value)
    except (TypeError, ValueError):
        return False
    return isinstance(value, int | float | str)


def _check(hint: object, value: object, path: str) -> str | None:
    """The first problem of `value` read as `hint` at `path`, or None."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    wrong = f"{path or 'the document'}: got {_shown(value)}, accepted {_describe(hint)}"
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None if type(None) in args else wrong
        options = [a for a in args if a is not type(None)]
        if all(_is_dataclass_type(a) for a in options):
            if not isinstance(value, dict | _Tagged):
                return wrong
            tag = value.tag if isinstance(value, _Tagged) else None
            named = [a for a in options if a.__name__ == tag]
            return _check((named or options)[0], value, path)  # untagged: the first, as Drake
        problems = [_check(a, value, path) for a in options]
        if None in problems:
            return None
        # The value itself fits none of the options: say all of them; else the inner problem.
        return wrong if problems[0].startswith(f"{path or 'the document'}: got ") else problems[0]
    if isinstance(value, _Tagged):
        value = value.value
    if origin is list:
        if not isinstance(value, list):
            return wrong
        item = args[0] if args else typing.Any
        return next(
            (p for i, v in enumerate(value) if (p := _check(item, v, f"{path}[{i}]"))), None
        )
    if origin is dict:
        if not isinstance(value, dict):
            return wrong
        item = args[1] if len(args) == 2 else typing.Any
        return next((p for k, v in value.items() if (p := _check(item, v, _join(path, k)))), None)
    if _is_dataclass_type(hint) or _drake_fields(hint) is not None:
        return _check_fields(hint, value, path) if isinstance(value, dict) else wrong
    if hint in (bool, int, float, str):
        return None if _fits_scalar(hint, value) else wrong
    return None


def _check_fields(schema: type, mapping: dict, path: str) -> str | None:
    hints = _drake_fields(schema) or typing.get_type_hints(schema)
    for key, value in mapping.items():
        if key not in hints:
            accepted = ", ".join(hints)
            # `{robot_ip:10.0.0.3}` is one key: YAML ends a key only at a colon and a space.
            hint = "; YAML needs a space after each colon (key: value)" if ":" in str(key) else ""
            return f"{_join(path, key)}: unknown field; accepted: {accepted}{hint}"
        problem = _check(hints[key], value, _join(path, key))
        if problem:
            return problem
    return None


def _join(path: str, key: object) -> str:
    return f"{path}.{key}" if path else str(key)


def _shown(value: object) -> str:
    if isinstance(value, _Tagged):
        return f"!{value.tag} {_shown(value.value)}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
