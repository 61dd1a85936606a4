"""Transfer functions: colour c(s) and extinction kappa(s) over the normalised scalar s.

A TF is piecewise linear between control points ``points`` (strictly increasing
in [0, 1]); ``color`` is linear RGB in [0, 1], ``extinction`` is kappa >= 0 per
unit world length.  Outside [points[0], points[-1]] the end values are held.
"""
import hashlib
import json

import numpy as np

from . import paraview
from .errors import PreintError
from .jsonfile import MAX_JSON_BYTES, json_numbers, read_json  # noqa: F401  (MAX_JSON_BYTES: public)


#: Where a TF's arrays come from: JSON keys of a file, or the medium's properties.
FILE_KEYS = {"points": "points", "color": "color", "extinction": "extinction", "albedo": "albedo"}
PROPERTY_KEYS = {"points": "tf_points", "color": "tf_color", "extinction": "tf_extinction", "albedo": "tf_albedo"}
MAX_POINTS = 1 << 20           # control points (a dense preset has ~4k)
#: The keys of the project's TF JSON ("description": free text, not read)
JSON_KEYS = ("points", "color", "extinction", "albedo", "description")


class TransferFunction:
    def __init__(self, points, color, extinction, source="transfer function", keys=FILE_KEYS, albedo=None):
        """``source`` names the file (or is None for properties); ``keys`` maps 'points',
        'color', 'extinction', 'albedo' to the names a message should use.  ``albedo``
        (optional, per point, grey or RGB in [0, 1]; default 0, a pure absorber) gives the
        scattering coefficient sigma_s = albedo kappa."""
        self.source = source or "properties"
        where = (lambda k: f"{source}: '{keys[k]}'") if source else (lambda k: f"{keys[k]}:")
        other = (lambda k: f"'{keys[k]}'") if source else (lambda k: keys[k])
        try:
            s = np.asarray(points, dtype=np.float64)
            c = np.asarray(color, dtype=np.float64)
            k = np.asarray(extinction, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise PreintError(f"{where('points')} 'points', 'color' and 'extinction' must be numeric arrays ({e})")
        if s.ndim != 1 or s.size == 0:
            raise PreintError(f"{where('points')} must be a non-empty list of numbers (shape {list(s.shape)})")
        if s.size > MAX_POINTS:
            raise PreintError(f"{where('points')} has {s.size} control points, over {MAX_POINTS}")
        if k.shape != s.shape:
            what = f"{k.size} entries" if k.ndim == 1 else f"shape {list(k.shape)}"
            raise PreintError(f"{where('extinction')} has {what}, but {other('points')} has {s.size} entries "
                              f"(one extinction per point, a flat list)")
        if c.ndim == 1 and c.size == s.size:  # grey values
            c = np.repeat(c[:, None], 3, axis=1)
        if c.shape != (s.size, 3):
            raise PreintError(f"{where('color')} must hold one [r, g, b] per point "
                              f"({s.size} points, got shape {list(c.shape)})")
        if albedo is None:
            a_ = np.zeros((s.size, 3))
        else:
            try:
                a_ = np.asarray(albedo, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise PreintError(f"{where('albedo')} must be numeric ({e})")
            if a_.ndim == 1 and a_.size == s.size:
                a_ = np.repeat(a_[:, None], 3, axis=1)
            if a_.shape != (s.size, 3):
                raise PreintError(f"{where('albedo')} must hold one value or [r, g, b] per point "
                                  f"({s.size} points, got shape {list(a_.shape)})")
        for name, a in (("points", s), ("color", c), ("extinction", k), ("albedo", a_)):
            if not np.all(np.isfinite(a)):
                raise PreintError(f"{where(name)} contains NaN or infinite values")
        if np.any(np.diff(s) <= 0):
            i = int(np.argmax(np.diff(s) <= 0))
            raise PreintError(f"{where('points')} must be strictly increasing "
                              f"(points[{i}] = {s[i]:g}, points[{i + 1}] = {s[i + 1]:g})")
        if s[0] < 0 or s[-1] > 1:
            raise PreintError(f"{where('points')} must lie in [0, 1] (normalised scalar), "
                              f"got [{s[0]:g}, {s[-1]:g}]")
        if np.any(k < 0):
            raise PreintError(f"{where('extinction')} must be >= 0 (found {k.min():g})")
        if np.any(c < 0) or np.any(c > 1):
            raise PreintError(f"{where('color')} must lie in [0, 1] (linear RGB), "
                              f"found [{c.min():g}, {c.max():g}]")
        if np.any(a_ < 0) or np.any(a_ > 1):
            raise PreintError(f"{where('albedo')} must lie in [0, 1], found [{a_.min():g}, {a_.max():g}]")
        self.points, self.color, self.extinction, self.albedo = s, c, k, a_

    # -- construction -------------------------------------------------------
    @classmethod
    def from_json(cls, path, preset=None, s_range=(0.0, 1.0), unit_distance=1.0, raw_of_s=None,
                  color_space=None, s_of_x=None, preset_only=()):
        """The project's JSON, or a ParaView preset (its x range mapped onto ``s_range``,
        opacity per ``unit_distance`` of world length; ``raw_of_s`` gives data values for a
        log scale).  ``color_space``: how the file's colours are encoded, ``srgb`` or
        ``linear``; None takes each format's own (presets: sRGB, as ParaView shows them;
        the project's JSON: linear).  ``preset_only``: the properties given that only a
        preset takes (they are refused with the project's JSON, which they would not change)."""
        d = read_json(path)
        source = f"transfer_function {path}"
        if paraview.is_preset(d):
            return cls.from_preset(paraview.pick(d, preset, source), s_range, unit_distance, source,
                                   raw_of_s=raw_of_s, color_space=color_space or "srgb", s_of_x=s_of_x)
        if preset:
            raise PreintError(f"tf_preset: '{preset}' given, but {path} is not a ParaView preset file")
        if preset_only:
            raise PreintError(f"{preset_only[0]}: places a ParaView preset's range or opacity, but {path} is the "
                              f"project's TF (points over s in [0, 1], extinction per unit length); leave it out")
        tf = cls.from_dict(d, source=source)
        if color_space == "srgb":
            tf = cls(tf.points, paraview.srgb_to_linear(tf.color), tf.extinction, source)
        return tf

    @classmethod
    def from_preset(cls, preset, s_range, unit_distance, source, **kw):
        """A ParaView or Slicer preset's TF (``paraview.preset_curve``, its keywords), with the
        preset's shading and gradient opacity, which the medium takes unless given its own."""
        curve = paraview.preset_curve(preset, s_range, unit_distance, source, **kw)
        tf = cls(curve.points, curve.color, curve.extinction, source=source)
        tf.preset_shading = curve.shading
        tf.preset_gradient_opacity = curve.gradient_opacity
        return tf

    @classmethod
    def from_dict(cls, d, source="transfer function"):
        if not isinstance(d, dict):
            raise PreintError(f"{source}: expected a JSON object with 'points', 'color', 'extinction'")
        missing = [k for k in ("points", "color", "extinction") if k not in d]
        if missing:
            raise PreintError(f"{source}: missing key(s) {', '.join(repr(m) for m in missing)}")
        unknown = [k for k in d if k not in JSON_KEYS]
        if unknown:       # a misspelt or foreign key would be dropped without a word
            raise PreintError(f"{source}: unknown key(s) {', '.join(repr(str(k)[:40]) for k in unknown[:5])} "
                              f"(known: {', '.join(JSON_KEYS)})")
        albedo = json_numbers(d["albedo"], f"{source}: 'albedo'") if "albedo" in d else None
        return cls(*(json_numbers(d[k], f"{source}: '{k}'") for k in ("points", "color", "extinction")),
                   source=source, albedo=albedo)

    def scaled(self, factor):
        """The same TF with extinction multiplied by ``factor``."""
        return TransferFunction(self.points, self.color, self.extinction * factor, self.source, albedo=self.albedo)

    @classmethod
    def from_tensors(cls, points, color, extinction, albedo=None):
        """From the medium's ``tf_points``, ``tf_color``, ``tf_extinction`` (and ``tf_albedo``;
        Dr.Jit or numpy); messages name those properties."""
        arrays = [np.asarray(a, dtype=np.float64) for a in (points, color, extinction)]
        return cls(*arrays, source=None, keys=PROPERTY_KEYS,
                   albedo=None if albedo is None else np.asarray(albedo, dtype=np.float64))

    @property
    def scatters(self):
        return bool(np.any(self.albedo > 0))

    def albedo_tf(self):
        """The TF with the albedo as its colour: its emission tables are the scattering's."""
        return TransferFunction(self.points, self.albedo, self.extinction, self.source)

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
        for a in (self.points, self.color, self.extinction) + ((self.albedo,) if self.scatters else ()):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def blend(self, other, w):
        """(1 - w) self + w other, exactly: both are piecewise linear, so their blend is
        piecewise linear on the union of their control points (ends held as each holds them)."""
        s = np.union1d(self.points, other.points)
        mix = lambda a, b: (1.0 - w) * a + w * b
        color = np.stack([mix(np.interp(s, self.points, self.color[:, c]),
                              np.interp(s, other.points, other.color[:, c])) for c in range(3)], axis=1)
        kappa = mix(np.interp(s, self.points, self.extinction), np.interp(s, other.points, other.extinction))
        albedo = np.stack([mix(np.interp(s, self.points, self.albedo[:, c]),
                               np.interp(s, other.points, other.albedo[:, c])) for c in range(3)], axis=1)
        return TransferFunction(s, np.clip(color, 0.0, 1.0), np.maximum(kappa, 0.0), "blended TF",
                                albedo=np.clip(albedo, 0.0, 1.0))

    def to_dict(self):
        d = {"points": self.points.tolist(), "color": self.color.tolist(), "extinction": self.extinction.tolist()}
        if self.scatters:
            d["albedo"] = self.albedo.tolist()
        return d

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
