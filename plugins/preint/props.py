"""Reading and checking plugin properties, with messages that name the property."""
import os

import mitsuba as mi

from .errors import PreintError


def _get(props, name, default, kind, required=False):
    if not props.has_property(name):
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


def get_transform(props, name):
    if not props.has_property(name):
        return mi.ScalarTransform4f()
    return mi.ScalarTransform4f(props[name])


def resolve_path(path, name):
    """Resolve relative to the scene file (Mitsuba's file resolver), as built-in plugins do."""
    resolved = str(mi.Thread.thread().file_resolver().resolve(path))
    if not os.path.isfile(resolved):
        raise PreintError(f"{name}: file not found: {path}")
    return resolved
