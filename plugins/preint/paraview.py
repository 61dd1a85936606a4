"""ParaView / VTK colour-map presets as transfer functions.

A preset is a JSON object (or an array of them, picked by ``Name``) with
``RGBPoints`` = [x, r, g, b, ...] and ``Points`` = [x, opacity, midpoint,
sharpness, ...].  Opacity between nodes follows VTK's vtkPiecewiseFunction:
the midpoint shifts where the curve reaches (y1 + y2) / 2, sharpness 0 is linear,
1 a step, in between a Hermite curve compressed towards the step.  Colours are
interpolated linearly in RGB.  Opacity per unit distance u becomes extinction
kappa = -ln(1 - o) / u.
"""
import numpy as np

from .errors import PreintError

OPACITY_MAX = 1.0 - 1e-6  # o = 1 would be infinite extinction


def is_preset(d):
    return isinstance(d, list) or (isinstance(d, dict) and "RGBPoints" in d)


def pick(d, name, source):
    if isinstance(d, list):
        if not d or not all(isinstance(p, dict) for p in d):
            raise PreintError(f"{source}: a ParaView preset file must hold an array of objects")
        if name:
            found = [p for p in d if p.get("Name") == name]
            if not found:
                names = ", ".join(repr(p.get("Name")) for p in d)
                raise PreintError(f"tf_preset: no preset named '{name}' in {source} (have {names})")
            return found[0]
        return d[0]
    return d


def _quads(preset, key, width, source):
    v = preset.get(key)
    if v is None:
        return None
    from .tf import json_numbers
    if not isinstance(v, list):
        raise PreintError(f"{source}: '{key}' must be a flat list of {width}-tuples, got {type(v).__name__}")
    a = json_numbers(v, f"{source}: '{key}'")
    if a.ndim != 1 or a.size == 0 or a.size % width:
        raise PreintError(f"{source}: '{key}' must be a flat list of {width}-tuples "
                          f"(got {a.size} numbers{'' if a.ndim == 1 else ', nested'})")
    a = a.reshape(-1, width)
    if not np.all(np.isfinite(a)):
        raise PreintError(f"{source}: '{key}' contains NaN or infinite values")
    if np.any(np.diff(a[:, 0]) < 0):
        raise PreintError(f"{source}: '{key}' x values must be sorted")
    return a


def piecewise(x, nodes):
    """vtkPiecewiseFunction's value at x for nodes (x, y, midpoint, sharpness), clamped."""
    x = np.asarray(x, dtype=np.float64)
    xs, ys = nodes[:, 0], nodes[:, 1]
    if len(nodes) == 1:
        return np.full_like(x, ys[0])
    i = np.clip(np.searchsorted(xs, x, side="left") - 1, 0, len(nodes) - 2)
    x1, x2, y1, y2 = xs[i], xs[i + 1], ys[i], ys[i + 1]
    mid = np.clip(nodes[i, 2], 1e-5, 1 - 1e-5)
    sharp = nodes[i, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(x2 > x1, (x - x1) / (x2 - x1), 1.0)
    s = np.clip(s, 0.0, 1.0)
    s = np.where(s < mid, 0.5 * s / mid, 0.5 + 0.5 * (s - mid) / (1 - mid))  # midpoint -> 1/2
    linear = (1 - s) * y1 + s * y2
    step = np.where(s < 0.5, y1, y2)
    p = 1.0 + 10.0 * sharp                       # compress towards the step
    sc = np.where(s < 0.5, 0.5 * (2 * s) ** p, np.where(s > 0.5, 1 - 0.5 * (2 * (1 - s)) ** p, s))
    ss, sss = sc * sc, sc * sc * sc
    h1, h2 = 2 * sss - 3 * ss + 1, -2 * sss + 3 * ss
    h3, h4 = sss - 2 * ss + sc, sss - ss
    t = (1 - sharp) * (y2 - y1)                  # one slope for both ends
    hermite = np.clip(h1 * y1 + h2 * y2 + (h3 + h4) * t, np.minimum(y1, y2), np.maximum(y1, y2))
    y = np.where(sharp > 0.99, step, np.where(sharp < 0.01, linear, hermite))
    y = np.where(x <= xs[0], ys[0], np.where(x >= xs[-1], ys[-1], y))
    return y


def preset_to_tf(preset, s_range, unit_distance, source, samples=4096):
    """(points, color, extinction) over s in [0, 1]: the preset's x range mapped onto s_range."""
    from .tf import TransferFunction
    rgb = _quads(preset, "RGBPoints", 4, source)
    if rgb is None:
        raise PreintError(f"{source}: a ParaView preset needs 'RGBPoints'")
    op = _quads(preset, "Points", 4, source)
    if op is None:
        op = np.array([[rgb[0, 0], 1.0, 0.5, 0.0], [rgb[-1, 0], 1.0, 0.5, 0.0]])
    if np.any(op[:, 1] < 0) or np.any(op[:, 1] > 1):
        raise PreintError(f"{source}: opacities in 'Points' must lie in [0, 1]")
    for col, name in ((2, "midpoint"), (3, "sharpness")):
        bad = (op[:, col] < 0) | (op[:, col] > 1)
        if np.any(bad):
            raise PreintError(f"{source}: 'Points' {name} must lie in [0, 1] "
                              f"(node {int(np.argmax(bad))}: {op[np.argmax(bad), col]:g})")
    if np.any(rgb[:, 1:] < 0) or np.any(rgb[:, 1:] > 1):
        raise PreintError(f"{source}: colours in 'RGBPoints' must lie in [0, 1]")
    if not unit_distance > 0:
        raise PreintError(f"opacity_unit_distance: must be > 0, got {unit_distance:g}")
    x_lo = min(rgb[0, 0], op[0, 0])
    x_hi = max(rgb[-1, 0], op[-1, 0])
    s_lo, s_hi = s_range
    if not (x_hi > x_lo and s_hi > s_lo):
        raise PreintError(f"{source}: the preset or the data has an empty scalar range "
                          f"(constant data?); give tf_range \"lo hi\"")
    to_x = lambda s: x_lo + (s - s_lo) / (s_hi - s_lo) * (x_hi - x_lo)
    to_s = lambda x: s_lo + (x - x_lo) / (x_hi - x_lo) * (s_hi - s_lo)
    nodes = np.concatenate([to_s(rgb[:, 0]), to_s(op[:, 0])])
    # unique in float32: the medium publishes the TF as float32 tensors
    s = np.unique(np.concatenate([np.linspace(0, 1, samples + 1),
                                  nodes[(nodes > 0) & (nodes < 1)]]).astype(np.float32)).astype(np.float64)
    x = to_x(s)
    color = np.stack([np.interp(x, rgb[:, 0], rgb[:, 1 + c]) for c in range(3)], axis=-1)
    o = np.minimum(piecewise(x, op), OPACITY_MAX)
    kappa = -np.log1p(-o) / unit_distance
    return TransferFunction(s, color, kappa, source=source)
