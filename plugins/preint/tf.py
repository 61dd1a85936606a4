"""Transfer functions: colour c(s) and extinction kappa(s) over the normalised scalar s.

A TF is piecewise linear between control points ``points`` (strictly increasing
in [0, 1]); ``color`` is linear RGB in [0, 1], ``extinction`` is kappa >= 0 per
unit world length.  Outside [points[0], points[-1]] the end values are held.
"""
import hashlib
import json
import os

import numpy as np

from .errors import PreintError


def read_json(path):
    if not os.path.isfile(path):
        raise PreintError(f"transfer_function: file not found: {path}")
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError) as e:
        raise PreintError(f"transfer_function: cannot read {path}: {e}")
    except json.JSONDecodeError as e:
        raise PreintError(f"transfer_function: malformed JSON in {path}: {e}")


class TransferFunction:
    def __init__(self, points, color, extinction, source="transfer function"):
        self.source = source
        try:
            s = np.asarray(points, dtype=np.float64)
            c = np.asarray(color, dtype=np.float64)
            k = np.asarray(extinction, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise PreintError(f"{source}: 'points', 'color' and 'extinction' must be numeric arrays ({e})")
        if s.ndim != 1 or s.size == 0:
            raise PreintError(f"{source}: 'points' must be a non-empty list of numbers")
        if k.shape != s.shape:
            raise PreintError(f"{source}: 'extinction' has {k.size} entries but 'points' has {s.size}")
        if c.ndim == 1 and c.size == s.size:  # grey values
            c = np.repeat(c[:, None], 3, axis=1)
        if c.shape != (s.size, 3):
            raise PreintError(f"{source}: 'color' must hold one [r, g, b] per point "
                              f"({s.size} points, got shape {list(c.shape)})")
        for name, a in (("points", s), ("color", c), ("extinction", k)):
            if not np.all(np.isfinite(a)):
                raise PreintError(f"{source}: '{name}' contains NaN or infinite values")
        if np.any(np.diff(s) <= 0):
            i = int(np.argmax(np.diff(s) <= 0))
            raise PreintError(f"{source}: 'points' must be strictly increasing "
                              f"(points[{i}] = {s[i]:g}, points[{i + 1}] = {s[i + 1]:g})")
        if s[0] < 0 or s[-1] > 1:
            raise PreintError(f"{source}: 'points' must lie in [0, 1] (normalised scalar), "
                              f"got [{s[0]:g}, {s[-1]:g}]")
        if np.any(k < 0):
            raise PreintError(f"{source}: 'extinction' must be >= 0 (found {k.min():g})")
        if np.any(c < 0) or np.any(c > 1):
            raise PreintError(f"{source}: 'color' must lie in [0, 1] (linear RGB)")
        self.points, self.color, self.extinction = s, c, k

    # -- construction -------------------------------------------------------
    @classmethod
    def from_json(cls, path, preset=None, s_range=(0.0, 1.0), unit_distance=1.0):
        """The project's JSON, or a ParaView preset (its x range mapped onto ``s_range``,
        opacity per ``unit_distance`` of world length)."""
        from . import paraview
        d = read_json(path)
        source = f"transfer_function {path}"
        if paraview.is_preset(d):
            return paraview.preset_to_tf(paraview.pick(d, preset, source), s_range, unit_distance, source)
        if preset:
            raise PreintError(f"tf_preset: '{preset}' given, but {path} is not a ParaView preset file")
        return cls.from_dict(d, source=source)

    @classmethod
    def from_dict(cls, d, source="transfer function"):
        if not isinstance(d, dict):
            raise PreintError(f"{source}: expected a JSON object with 'points', 'color', 'extinction'")
        missing = [k for k in ("points", "color", "extinction") if k not in d]
        if missing:
            raise PreintError(f"{source}: missing key(s) {', '.join(repr(m) for m in missing)}")
        return cls(d["points"], d["color"], d["extinction"], source=source)

    def scaled(self, factor):
        """The same TF with extinction multiplied by ``factor``."""
        return TransferFunction(self.points, self.color, self.extinction * factor, self.source)

    # -- evaluation ---------------------------------------------------------
    def __call__(self, s):
        """Exact (kappa, color) at scalar values ``s`` (numpy)."""
        s = np.asarray(s, dtype=np.float64)
        kappa = np.interp(s, self.points, self.extinction)
        color = np.stack([np.interp(s, self.points, self.color[:, i]) for i in range(3)], axis=-1)
        return kappa, color

    def sample(self, n):
        """``n`` entries at s_j = j / (n - 1): the table every classification reads."""
        return self(np.linspace(0.0, 1.0, n))

    @property
    def max_extinction(self):
        return float(self.extinction.max())

    @property
    def key(self):
        """Content hash: tables are cached per (TF, size, step)."""
        h = hashlib.sha1()
        for a in (self.points, self.color, self.extinction):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def to_dict(self):
        return {"points": self.points.tolist(), "color": self.color.tolist(),
                "extinction": self.extinction.tolist()}

    def save(self, path):
        """Write the project's JSON form; returns ``path`` as a string."""
        with open(path, "w") as f:
            json.dump(self.to_dict(), f)
        return str(path)


def dr_interp(s, xp, fp):
    """np.interp in Dr.Jit: piecewise-linear fp(xp) at s, end values held (exact TF)."""
    import drjit as dr
    import mitsuba as mi
    n = len(xp)
    if n == 1:
        return dr.full(mi.Float, float(fp[0]), dr.width(s))
    X, Fv = mi.Float(np.asarray(xp, np.float32)), mi.Float(np.asarray(fp, np.float32))
    j = dr.binary_search(0, n - 2, lambda i: dr.gather(mi.Float, X, i + 1) <= s)
    j = dr.clip(mi.UInt32(j), 0, n - 2)
    x0, x1 = dr.gather(mi.Float, X, j), dr.gather(mi.Float, X, j + 1)
    w = dr.clip((s - x0) / (x1 - x0), 0.0, 1.0)
    return dr.lerp(dr.gather(mi.Float, Fv, j), dr.gather(mi.Float, Fv, j + 1), w)
