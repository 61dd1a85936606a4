"""Reading and checking plugin properties, with messages that name the property."""
import os

import mitsuba as mi

from .errors import PreintError


def _get(props, name, default, kind, required=False):
    if not name in props:
        if required:
            raise PreintError(f"{name}: required property is missing")
        return default
    try:
        return props[name]
    except Exception as e:
        raise PreintError(f"{name}: expected {kind} ({e})")


def get_string(props, name, default="", required=False):
    v = _get(props, name, default, "a string", required)
    if not isinstance(v, str):
        raise PreintError(f"{name}: expected a string, got {v!r}")
    return v


def get_float(props, name, default):
    v = _get(props, name, default, "a number")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PreintError(f"{name}: expected a number, got {v!r}")
    return float(v)


def get_int(props, name, default):
    v = _get(props, name, default, "an integer")
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise PreintError(f"{name}: expected an integer, got {v!r}")
    return v


def get_bool(props, name, default):
    v = _get(props, name, default, "a boolean")
    if not isinstance(v, bool):
        raise PreintError(f"{name}: expected true or false, got {v!r}")
    return v


def get_numbers(props, name, count, kind=float):
    """``count`` numbers from a string property such as "lo hi"; None when absent."""
    if name not in props:
        return None
    text = get_string(props, name)
    try:
        values = tuple(kind(float(v)) if kind is int else kind(v) for v in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) != count:
        raise PreintError(f"{name}: expected {count} numbers, got '{text}'")
    return values


def get_transform(props, name):
    if not name in props:
        return mi.ScalarTransform4f()
    v = props[name]  # stored in double precision (ScalarAffineTransform4d)
    try:
        return mi.ScalarTransform4f(mi.ScalarMatrix4f(v.matrix))
    except (AttributeError, TypeError):
        raise PreintError(f"{name}: expected a transform, got {v!r}")


def resolve_path(path, name):
    """Resolve relative to the scene file (Mitsuba's file resolver), as built-in plugins do."""
    resolved = str(mi.file_resolver().resolve(path))
    if not os.path.isfile(resolved):
        raise PreintError(f"{name}: file not found: {path}")
    return resolved
