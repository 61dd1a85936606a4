"""Reading and checking plugin properties, with messages that name the property."""
import math
import os

import mitsuba as mi
import numpy as np

from .errors import PreintError
from .files import problem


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


def get_float(props, name, default, lo=None, hi=None, lo_open=False):
    """A finite number, optionally in [lo, hi] (or (lo, hi] with ``lo_open``)."""
    v = _get(props, name, default, "a number")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PreintError(f"{name}: expected a number, got {v!r}")
    v = float(v)
    check_range(name, v, lo, hi, lo_open)
    return v


def check_range(name, v, lo=None, hi=None, lo_open=False):
    if not math.isfinite(v):
        raise PreintError(f"{name}: must be a finite number, got {v:g}")
    below = lo is not None and (v <= lo if lo_open else v < lo)
    if below or (hi is not None and v > hi):
        interval = (f"{'(' if lo_open else '['}{'-inf' if lo is None else f'{lo:g}'}, "
                    f"{'inf)' if hi is None else f'{hi:g}]'}")
        raise PreintError(f"{name}: must lie in {interval}, got {v:g}")


def get_int(props, name, default, lo=None, hi=None):
    v = _get(props, name, default, "an integer")
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise PreintError(f"{name}: expected an integer, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        bound = (f"must lie in [{lo}, {hi}]" if lo is not None and hi is not None
                 else f"must be >= {lo}" if lo is not None else f"must be <= {hi}")
        raise PreintError(f"{name}: {bound}, got {v}")
    return v


def get_bool(props, name, default):
    v = _get(props, name, default, "a boolean")
    if not isinstance(v, bool):
        raise PreintError(f"{name}: expected true or false, got {v!r}")
    return v


def number_list(name, text, expected, shown=80):
    """The numbers of a string property such as "a b c d ..." (spaces or commas); anything
    that is not one is refused as "{name}: expected {expected}, got '...'" (the text's first
    ``shown`` characters)."""
    try:
        return [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise PreintError(f"{name}: expected {expected}, got '{text[:shown]}'")


def get_numbers(props, name, count, kind=float):
    """``count`` numbers from a string property such as "lo hi"; None when absent."""
    if name not in props:
        return None
    text = get_string(props, name)
    noun = "whole numbers" if kind is int else "numbers"
    values = tuple(number_list(name, text, f"{count} {noun}"))
    if len(values) != count:
        raise PreintError(f"{name}: expected {count} {noun}, got '{text[:80]}'")
    if not all(math.isfinite(v) for v in values):
        raise PreintError(f"{name}: expected {count} finite {noun}, got '{text[:80]}'")
    if kind is int:
        if not all(v.is_integer() for v in values):
            raise PreintError(f"{name}: expected {count} whole numbers, got '{text[:80]}'")
        return tuple(int(v) for v in values)
    return values


def get_transform(props, name):
    if not name in props:
        return mi.ScalarTransform4f()
    v = props[name]  # stored in double precision (ScalarAffineTransform4d)
    try:
        m = np.array(v.matrix, dtype=np.float64)
    except (AttributeError, TypeError):
        raise PreintError(f"{name}: expected a transform, got {v!r}")
    with np.errstate(over="ignore"):
        m32 = m.astype(np.float32)            # what the renderer computes with
    if not np.all(np.isfinite(m32)):
        raise PreintError(f"{name}: the transform has NaN or infinite entries (or beyond float32's range)")
    lin = m32[:3, :3].astype(np.float64)
    scale = float(np.abs(lin).max())
    if scale == 0 or abs(np.linalg.det(lin / scale)) < 1e-12:
        raise PreintError(f"{name}: the transform is singular or nearly so (a zero or vanishing scale)")
    return mi.ScalarTransform4f(mi.ScalarMatrix4f(m32))


def resolve_path(path, name):
    """Resolve relative to the scene file (Mitsuba's file resolver), as built-in plugins do."""
    resolver = mi.file_resolver()
    resolved = str(resolver.resolve(path))
    if not os.path.isfile(resolved):
        # where it was looked for: the resolver's first folder (while a scene loads, its own)
        full = os.path.normpath(os.path.join(str(resolver[0]) if len(resolver) else os.getcwd(), resolved))
        line = problem(name, full) or f"{name}: file not found: {full}"
        raise PreintError(line + (f" (given as '{path}')" if path != full else ""))
    return resolved
