"""ParaView / VTK colour-map presets as transfer functions.

A preset is a JSON object (or an array of them, picked by ``Name``) with
``RGBPoints`` = [x, r, g, b, ...] and ``Points`` = [x, opacity, midpoint,
sharpness, ...].  Opacity between nodes follows VTK's vtkPiecewiseFunction:
the midpoint shifts where the curve reaches (y1 + y2) / 2, sharpness 0 is linear,
1 a step, in between a Hermite curve compressed towards the step.  A preset without
``Points`` gets ParaView's default opacity, a ramp from 0 to 1 over its range.

Colours are interpolated as vtkColorTransferFunction does in the preset's
``ColorSpace``: ``RGB``; ``HSV`` (the shorter way round the hue circle); ``Lab`` /
``CIELAB`` (CIE L*a*b*, D65, from sRGB-encoded values); ``Diverging`` (Moreland 2009,
"Diverging Color Maps for Scientific Visualization": in Msh, through an unsaturated
white between two saturated colours of distant hue); ``Step`` (each node's colour from
just past the previous node up to it, as VTK does).  Colours outside the display gamut
are scaled by their largest channel, as vtkMath does.  ``UseLogScale`` interpolates in log10 of the data values.  The colours
are display (sRGB-encoded) values; the renderer gets them converted to linear RGB
(``tf_color_space`` = ``srgb``, the default for presets) or as they are (``linear``).
Opacity per unit distance u becomes extinction kappa = -ln(1 - o) / u.
"""
import os
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import PreintError
from .jsonfile import json_numbers

OPACITY_MAX = 1.0 - 1e-6  # o = 1 would be infinite extinction


LIBRARY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "presets")


_library = {}


def library():
    """{name: preset} of the presets shipped with the package (plugins/preint/presets/*.json,
    written by scripts/make_presets.py from ParaView's and 3D Slicer's published files):
    ParaView's colour maps, then Slicer's volume presets.  Read once per process."""
    import json
    if not _library:
        for name in sorted(os.listdir(LIBRARY)) if os.path.isdir(LIBRARY) else []:
            if name.endswith(".json"):
                with open(os.path.join(LIBRARY, name)) as f:
                    for p in json.load(f):
                        _library.setdefault(p["Name"], dict(p, File=os.path.join(LIBRARY, name)))
    return _library


def find_preset(name):
    """(path of the library file holding the preset, its name): ``name`` exactly, else
    case-insensitively; an unknown name is refused naming the closest ones."""
    import difflib
    lib = library()
    if name in lib:
        return lib[name]["File"], name
    folded = {n.casefold(): n for n in lib}
    if name.casefold() in folded:
        n = folded[name.casefold()]
        return lib[n]["File"], n
    close = [folded[c] for c in difflib.get_close_matches(name.casefold(), list(folded), n=3, cutoff=0.5)]
    hint = f"; closest: {', '.join(repr(c) for c in close)}" if close else ""
    raise PreintError(f"tf_preset: no preset named '{name}' among the library's {len(lib)}{hint} "
                      f"('preint presets' lists them); or give transfer_function")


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
    if not isinstance(v, list):
        raise PreintError(f"{source}: '{key}' must be a flat list of {width}-tuples, got {type(v).__name__}")
    a = json_numbers(v, f"{source}: '{key}'")
    if a.ndim != 1 or a.size == 0 or a.size % width:
        raise PreintError(f"{source}: '{key}' must be a flat list of {width}-tuples "
                          f"(got {a.size} numbers{'' if a.ndim == 1 else ', nested'})")
    a = a.reshape(-1, width)
    if not np.all(np.isfinite(a)):
        raise PreintError(f"{source}: '{key}' contains NaN or infinite values")
    if np.any(a[1:, 0] < a[:-1, 0]):          # (compared, not subtracted: +-1e308 overflows)
        raise PreintError(f"{source}: '{key}' x values must be sorted")
    return a


COLOR_SPACES = ("RGB", "HSV", "Lab", "CIELAB", "Diverging", "Step")
_M_RGB_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_M_XYZ_RGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
_WHITE = np.array([0.9505, 1.000, 1.089])          # D65, as vtkMath uses


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)


def linear_to_srgb(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c > 0.0031308, 1.055 * np.maximum(c, 0.0031308) ** (1 / 2.4) - 0.055, 12.92 * c)


def rgb_to_lab(rgb):
    """sRGB-encoded colours (..., 3) to CIE L*a*b* (D65)."""
    xyz = srgb_to_linear(rgb) @ _M_RGB_XYZ.T / _WHITE
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def lab_to_rgb(lab):
    fy = (lab[..., 0] + 16) / 116
    f = np.stack([lab[..., 1] / 500 + fy, fy, fy - lab[..., 2] / 200], -1)
    xyz = np.where(f ** 3 > 0.008856, f ** 3, (f - 16 / 116) / 7.787) * _WHITE
    rgb = linear_to_srgb(xyz @ _M_XYZ_RGB.T)
    # out of gamut: scale by the largest channel (keeps the hue), then clip below, as vtkMath
    peak = rgb.max(-1, keepdims=True)
    return np.maximum(np.where(peak > 1.0, rgb / np.maximum(peak, 1e-30), rgb), 0.0)


def rgb_to_hsv(rgb):
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    v, mn = rgb.max(-1), rgb.min(-1)
    delta = v - mn
    with np.errstate(divide="ignore", invalid="ignore"):
        sat = np.where(v > 0, delta / v, 0.0)
        h = np.where(delta == 0, 0.0,
                     np.where(v == r, (g - b) / delta, np.where(v == g, 2 + (b - r) / delta, 4 + (r - g) / delta)))
    return np.stack([(h / 6) % 1.0, sat, v], -1)


def hsv_to_rgb(hsv):
    h, sat, v = hsv[..., 0] % 1.0, hsv[..., 1], hsv[..., 2]
    i = np.floor(h * 6).astype(int) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - sat), v * (1 - f * sat), v * (1 - (1 - f) * sat)
    table = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    return np.stack([np.choose(i, [row[k] for row in table]) for k in range(3)], -1)


def _lab_to_msh(lab):
    m = np.linalg.norm(lab, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sat = np.where(m > 0, np.arccos(np.clip(lab[..., 0] / np.maximum(m, 1e-30), -1, 1)), 0.0)
    return np.stack([m, sat, np.arctan2(lab[..., 2], lab[..., 1])], -1)


def _msh_to_lab(msh):
    m, sat, h = msh[..., 0], msh[..., 1], msh[..., 2]
    return np.stack([m * np.cos(sat), m * np.sin(sat) * np.cos(h), m * np.sin(sat) * np.sin(h)], -1)


def _adjust_hue(msh, m_unsat):
    """Moreland's hue spin for interpolating a saturated colour to an unsaturated one."""
    m, sat, h = msh[..., 0], msh[..., 1], msh[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        spin = sat * np.sqrt(np.maximum(m_unsat ** 2 - m ** 2, 0.0)) / (m * np.sin(sat))
    spin = np.nan_to_num(spin)
    return np.where(m >= m_unsat - 0.1, h, np.where(h > -0.3 * np.pi, h + spin, h - spin))


def _diverging(c1, c2, w):
    """Moreland's diverging interpolation between sRGB colours c1, c2 (..., 3) at w (...)."""
    msh1, msh2 = _lab_to_msh(rgb_to_lab(c1)), _lab_to_msh(rgb_to_lab(c2))
    dh = np.abs(((msh1[..., 2] - msh2[..., 2]) + np.pi) % (2 * np.pi) - np.pi)
    split = (msh1[..., 1] > 0.05) & (msh2[..., 1] > 0.05) & (dh > 0.33 * np.pi)
    m_mid = np.maximum(np.maximum(msh1[..., 0], msh2[..., 0]), 88.0)
    white = np.stack([m_mid, np.zeros_like(m_mid), np.zeros_like(m_mid)], -1)
    first = split & (w < 0.5)
    msh2 = np.where(first[..., None], white, msh2)
    msh1 = np.where((split & ~first)[..., None], white, msh1)
    w = np.where(first, 2 * w, np.where(split, 2 * w - 1, w))
    unsat1, unsat2 = (msh1[..., 1] < 0.05) & (msh2[..., 1] > 0.05), (msh2[..., 1] < 0.05) & (msh1[..., 1] > 0.05)
    msh1[..., 2] = np.where(unsat1, _adjust_hue(msh2, msh1[..., 0]), msh1[..., 2])
    msh2[..., 2] = np.where(unsat2, _adjust_hue(msh1, msh2[..., 0]), msh2[..., 2])
    return lab_to_rgb(_msh_to_lab((1 - w)[..., None] * msh1 + w[..., None] * msh2))


def interpolate_colors(p, pos, rgb, space, source="preset"):
    """Colours (M, 3) at positions ``p`` between nodes at ``pos`` (sorted) with sRGB-encoded
    colours ``rgb`` (N, 3), in the colour space ``space``, end colours held outside."""
    if space not in COLOR_SPACES:
        raise PreintError(f"{source}: unknown 'ColorSpace' '{space}' (one of {', '.join(COLOR_SPACES)})")
    p = np.asarray(p, dtype=np.float64)
    if len(pos) == 1:
        return np.repeat(rgb[:1], len(p), axis=0)
    i = np.clip(np.searchsorted(pos, p, side="right") - 1, 0, len(pos) - 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.clip(np.where(pos[i + 1] > pos[i], (p - pos[i]) / (pos[i + 1] - pos[i]), 1.0), 0.0, 1.0)
    c1, c2 = rgb[i], rgb[i + 1]
    if space == "RGB":
        out = (1 - w)[:, None] * c1 + w[:, None] * c2
    elif space == "Step":     # a node's colour from just past the previous node up to it
        out = np.where((w > 0)[:, None], c2, c1)
    elif space == "HSV":
        h1, h2 = rgb_to_hsv(c1), rgb_to_hsv(c2)
        wrap = np.abs(h2[:, 0] - h1[:, 0]) > 0.5           # go the shorter way round
        h1[:, 0] = np.where(wrap & (h1[:, 0] > h2[:, 0]), h1[:, 0] - 1, h1[:, 0])
        h2[:, 0] = np.where(wrap & (h2[:, 0] >= h1[:, 0] + 0.5), h2[:, 0] - 1, h2[:, 0])
        out = hsv_to_rgb((1 - w)[:, None] * h1 + w[:, None] * h2)
    elif space in ("Lab", "CIELAB"):
        out = lab_to_rgb((1 - w)[:, None] * rgb_to_lab(c1) + w[:, None] * rgb_to_lab(c2))
    else:
        out = _diverging(c1, c2, w)
    out = np.where((p <= pos[0])[:, None], rgb[0], np.where((p >= pos[-1])[:, None], rgb[-1], out))
    return np.clip(out, 0.0, 1.0)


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


#: How far the TF a preset becomes may depart from the preset's own curve, sampled densely:
#: colour (absolute) and extinction (relative, with a floor of 1e-7 of its largest)
COLOR_TOL = 2e-4
KAPPA_TOL = 5e-5


def simplify(x, y, tol):
    """Indices of the points of the polyline (x, y (n, k)) to keep so that every other one
    lies within its tolerance ``tol`` (n, k) of the chord between the kept ones around it,
    in every channel: Douglas-Peucker, the ends kept.  The exact TF walks over every control
    point a segment crosses, so a preset sampled at 16k points for its colour space (a Lab
    map) cost 7 s a 128^2 frame; its curve needs a few hundred."""
    n = len(x)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        w = ((x[i + 1:j] - x[i]) / (x[j] - x[i]))[:, None]
        dev = (np.abs(y[i + 1:j] - ((1 - w) * y[i] + w * y[j])) / tol[i + 1:j]).max(axis=1)
        k = int(np.argmax(dev))
        if dev[k] > 1.0:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep)


@dataclass(frozen=True)
class PresetCurve:
    """A preset as the piecewise-linear curves it becomes over s: control points, linear
    RGB, extinction; Slicer's Phong coefficients and gradient-opacity pairs, or None."""
    points: np.ndarray
    color: np.ndarray
    extinction: np.ndarray
    shading: Optional[dict]
    gradient_opacity: Optional[np.ndarray]


def preset_curve(preset, s_range, unit_distance, source, samples=4096, raw_of_s=None, color_space="srgb",
                 s_of_x=None):
    """The curve (``PresetCurve``) over s in [0, 1] of a preset whose x range is mapped onto s_range (raw data values
    from ``raw_of_s`` for a log scale), sampled densely enough for its colour space.  An
    ``Absolute`` preset (3D Slicer's: x in data units, HU for CT) is placed by ``s_of_x``
    (data value -> s) instead, when given: it is never rescaled to the data's range."""
    if not isinstance(preset, dict):
        raise PreintError(f"{source}: a ParaView preset must be a JSON object")
    rgb = _quads(preset, "RGBPoints", 4, source)
    op = _quads(preset, "Points", 4, source)
    if rgb is None:
        raise PreintError(f"{source}: a ParaView preset needs 'RGBPoints'"
                          + (" (it has only 'Points')" if op is not None else " (it has neither colours nor opacities)"))
    space = preset.get("ColorSpace", "RGB")
    if not isinstance(space, str) or space not in COLOR_SPACES:
        raise PreintError(f"{source}: unknown 'ColorSpace' {json_repr(space)} (one of {', '.join(COLOR_SPACES)})")
    log = preset.get("UseLogScale", False)
    if log not in (True, False, 0, 1) or isinstance(log, float):
        raise PreintError(f"{source}: 'UseLogScale' must be true or false, got {json_repr(log)}")
    if op is None:   # ParaView's default opacity: a ramp from 0 to 1 over the colour range
        op = np.array([[rgb[0, 0], 0.0, 0.5, 0.0], [rgb[-1, 0], 1.0, 0.5, 0.0]])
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
    if preset.get("Absolute") and s_of_x is not None:
        s_lo, s_hi = float(s_of_x(x_lo)), float(s_of_x(x_hi))
    if not (x_hi > x_lo and s_hi > s_lo):
        raise PreintError(f"{source}: the preset or the data has an empty scalar range "
                          f"(constant data?); give tf_range \"lo hi\"")
    if not np.isfinite(x_hi / 2 - x_lo / 2) or abs(x_hi / 2 - x_lo / 2) > 8e307:
        raise PreintError(f"{source}: the preset's points span {x_lo:g} .. {x_hi:g}, a width that overflows "
                          f"(keep its x within +-1e307)")
    to_x = lambda s: x_lo + (s - s_lo) / (s_hi - s_lo) * (x_hi - x_lo)
    to_s = lambda x: s_lo + (x - x_lo) / (x_hi - x_lo) * (s_hi - s_lo)
    nodes = np.concatenate([to_s(rgb[:, 0]), to_s(op[:, 0])])
    # samples over the preset's own range (where it varies), finer for the curved colour
    # spaces, and the midpoints of Diverging segments (where the curve may kink at white)
    dense = samples if space in ("RGB", "Step") else 4 * samples
    lo, hi = max(to_s(x_lo), 0.0), min(to_s(x_hi), 1.0)
    grid = [np.linspace(0, 1, samples + 1), np.linspace(lo, hi, dense + 1) if hi > lo else [],
            nodes[(nodes > 0) & (nodes < 1)]]
    if space == "Diverging":
        mids = to_s(0.5 * (rgb[1:, 0] + rgb[:-1, 0]))
        grid.append(mids[(mids > 0) & (mids < 1)])
    if space == "Step":   # a jump just past each colour node: sample there too
        inner = to_s(rgb[:-1, 0])
        grid.append(inner[(inner > 0) & (inner < 1 - 1e-5)] + 1e-5)
    # unique in float32: the medium publishes the TF as float32 tensors
    s = np.unique(np.concatenate(grid).astype(np.float32)).astype(np.float64)
    if log:
        # positions in log10 of the data values the preset is mapped onto
        raw_of_s = raw_of_s or (lambda v: v)
        v_lo, v_hi = raw_of_s(s_lo), raw_of_s(s_hi)
        if not v_lo > 0:
            raise PreintError(f"{source}: 'UseLogScale' needs data values above 0, but the range is "
                              f"[{v_lo:g}, {v_hi:g}]; give tf_range \"lo hi\" with lo > 0")
        position = lambda s_: np.log10(np.clip(raw_of_s(s_), v_lo, v_hi))
        p, p_rgb, p_op = position(s), position(to_s(rgb[:, 0])), position(to_s(op[:, 0]))
    else:
        p, p_rgb, p_op = to_x(s), rgb[:, 0], op[:, 0]
    color = interpolate_colors(p, p_rgb, rgb[:, 1:], space, source)
    if color_space == "srgb":       # display values, as ParaView shows them -> linear RGB
        color = srgb_to_linear(color)
    o = np.minimum(piecewise(p, np.column_stack([p_op, op[:, 1:]])), OPACITY_MAX)
    kappa = -np.log1p(-o) / unit_distance
    color = np.clip(color, 0.0, 1.0)
    tol = np.column_stack([np.full((len(s), 3), COLOR_TOL), KAPPA_TOL * kappa + 1e-7 * max(kappa.max(), 1e-30)])
    keep = simplify(s, np.column_stack([color, kappa]), tol)
    g = preset.get("GradientOpacity")                # Slicer's, pairs (gradient magnitude, factor)
    return PresetCurve(s[keep], color[keep], kappa[keep], preset.get("Shading"),     # Slicer's Phong coefficients
                       None if g is None else np.asarray(g, dtype=np.float64).reshape(-1, 2))


def json_repr(v):
    import json
    try:
        return json.dumps(v)[:40]
    except (TypeError, ValueError):
        return repr(v)[:40]
