"""The ``preint`` integrator's settings: every property read and checked once, frozen.

A render reads its settings and never writes them; what changes per render (the shader,
the lights, skipping's grid) travels in a ``march.Wavefront`` instead.
"""
from dataclasses import dataclass
from typing import Optional, Tuple

import mitsuba as mi
import numpy as np

from . import scattering, shading, tables
from .blend import BLENDS, Integral
from .classify import MODES
from .errors import PreintError
from .props import get_bool, get_float, get_int, get_string, number_list
from .segments import SEGMENTS
from .tfeval import TF_EVALS
from .volume import MAX_DIMENSION

#: Smallest step in voxels: below it float32 compositing of ~1e-5 opacities drifts
#: (a constant volume came out 0.5 % brighter than light allows at 1e-4).
MIN_STEP = 1.0 / 256
#: Isosurfaces a render may hold (each costs a test per segment)
MAX_ISO_VALUES = 16
#: segments="cubic": every cell piece is pre-integrated as this many linear parts of the
#: exact cubic s(t) that the cell's 8 voxels give along the ray (one fetch a piece).  A
#: part's error falls as 1 / K^2 and its cost is a table lookup: at 8 (parts of 1/8 voxel
#: at one voxel's step) preint_1d's error on the comb TF is 0.0002-0.0005 on the CT head
#: and the walnut in perspective, a frame 1.5x that at 4 (scripts/bench.py --only quality).
#: That is the tables' default; with the exact TF (tf_eval="exact") the default is 1.
CUBIC_PARTS = 8
MAX_CUBIC_PARTS = 64


@dataclass(frozen=True)
class Iso:
    """Isosurfaces: normalised scalar values, their opacity, and the bisection steps that
    find a hit to 1e-3 voxel within a segment."""
    values: Tuple[float, ...]
    opacity: float
    steps: int


@dataclass(frozen=True)
class Settings:
    mode: type                      # the classification's class (classify.MODES; .name its name)
    step_size: float                # voxel lengths
    table_size: Optional[int]       # None: automatic per TF (tables.auto_size)
    tf_eval: type                   # tfeval.ExactTF (the piecewise-linear TF, exact.py) or TableTF
    max_table_bytes: int
    ert_threshold: float
    emission: bool
    skipping: Optional[bool]        # None: decided per volume and TF
    macro_cell: Optional[int]       # None: automatic
    jitter: bool
    segments: type                  # the segment kind's class (segments.SEGMENTS; .name its name)
    cubic_parts: int
    shading: str
    phong: Optional[tuple]          # the volume's (ka, kd, ks, p), None when unlit
    surface_phong: tuple            # the isosurfaces' coefficients
    phong_given: bool               # were any of them given (else a preset's may stand in)
    iso: Optional[Iso]
    scattering: scattering.ScatteringModel
    shadows: scattering.ShadowModel
    blend: type = Integral          # blend.BLENDS: the integral, or a statistic of s classified once
    clip_planes: tuple = ()         # world planes (a, b, c, d): keep a x + b y + c z + d >= 0

    @property
    def exact(self):
        return self.tf_eval.exact

    @property
    def classification(self):
        """The mode's class (its registry entry): ``mode``."""
        return self.mode

    @classmethod
    def from_props(cls, props):
        """Read and check every property, in the order the messages have always come."""
        mode = get_string(props, "classification", "preint")
        if mode not in MODES:
            raise PreintError(f"classification: unknown mode '{mode}' (one of {', '.join(MODES)})")
        step_size = _step_size(props)
        max_table_bytes, table_size, ert = _table_properties(props)
        tf_eval = _tf_eval(props, table_size)
        emission = get_bool(props, "emission", True)
        skipping, macro_cell = _skipping_properties(props)
        segments, jitter, cubic_parts = _segment_properties(props, tf_eval)
        shading_model = shading.check(get_string(props, "shading", "none"))
        coefficients = shading.read_properties(props) \
            if shading_model == "phong" or "iso_values" in props else tuple(shading.DEFAULTS.values())
        iso = _iso_properties(props, step_size)
        scatter = get_string(props, "scattering", "none")
        if scatter not in scattering.SCATTERING:
            raise PreintError(f"scattering: unknown model '{scatter}' (one of {', '.join(scattering.SCATTERING)})")
        shadows = get_string(props, "shadows", "grid") if scatter == "single" else "grid"
        blend = _blend(props, segments, jitter, shading_model, iso, scatter)
        if not blend.composites:
            segments = "cubic"
        if segments is None:           # the default: see DEFAULT_SEGMENTS
            lit = shading_model != "none" or iso is not None or scatter != "none"
            segments = "even" if jitter or tf_eval == "table" else ("cells" if lit else "cubic")
        if shadows not in scattering.SHADOWS:
            raise PreintError(f"shadows: unknown value '{shadows}' (one of {', '.join(scattering.SHADOWS)})")
        if not SEGMENTS[segments].lit and (shading_model != "none" or iso is not None or scatter != "none"):
            raise PreintError(f"segments: '{segments}' renders the unlit volume (no shading, iso_values or "
                              f"scattering); use 'cells'")
        if tf_eval == "table":
            _check_table_budget(MODES[mode].table_kind, table_size, max_table_bytes)
        if not (mi.is_rgb or mi.is_monochromatic) or mi.is_polarized:
            raise PreintError(f"preint: variant '{mi.variant()}' is not supported (use an RGB or mono variant)")
        return cls(mode=MODES[mode], step_size=step_size, table_size=table_size, tf_eval=TF_EVALS[tf_eval],
                   max_table_bytes=max_table_bytes,
                   ert_threshold=ert, emission=emission, skipping=skipping, macro_cell=macro_cell,
                   jitter=jitter, segments=SEGMENTS[segments], cubic_parts=cubic_parts, shading=shading_model,
                   phong=coefficients if shading_model == "phong" else None, surface_phong=coefficients,
                   phong_given=any(k in props for k in shading.DEFAULTS),
                   iso=iso, scattering=scattering.SCATTERING[scatter], shadows=scattering.SHADOWS[shadows],
                   blend=blend, clip_planes=_clip_planes(props))


def _step_size(props):
    if "step_size" in props:
        step = get_float(props, "step_size", 1.0)
        if not step > 0:   # the historical message, kept: tests and users grep for it
            raise PreintError(f"step_size: must be > 0 (in voxel lengths), got {step:g}")
    return get_float(props, "step_size", 1.0, lo=MIN_STEP)


def _table_properties(props):
    """(max_table_bytes, table_size or None: automatic, ert_threshold)."""
    max_table_bytes = int(get_float(props, "max_table_mib", tables.DEFAULT_MAX_TABLE_BYTES / 2**20,
                                    lo=0.0, hi=2**20, lo_open=True) * 2**20)
    table_size = get_int(props, "table_size", 256, hi=tables.MAX_TABLE_SIZE) if "table_size" in props else None
    if table_size == 0:            # automatic, as not given: a scene's $table_size default can ask for it
        table_size = None
    if table_size is not None and table_size < 2:
        raise PreintError(f"table_size: needs at least 2 entries (or 0: automatic), got {table_size}")
    ert = get_float(props, "ert_threshold", 1e-3)
    if not 0 <= ert < 1:
        raise PreintError(f"ert_threshold: must lie in [0, 1), got {ert:g}")
    return max_table_bytes, table_size, ert


#: How the TF is integrated: as the piecewise-linear function it is, or through N-entry tables
TF_EVAL = tuple(TF_EVALS)


def _tf_eval(props, table_size):
    """'exact' unless a table is asked for: ``tf_eval="table"``, or a ``table_size`` given
    (a size means a table; it is not ignored)."""
    default = "table" if table_size is not None else "exact"
    v = get_string(props, "tf_eval", default)
    if v not in TF_EVAL:
        raise PreintError(f"tf_eval: unknown value '{v}' (one of {', '.join(TF_EVAL)})")
    if v == "exact" and table_size is not None:
        raise PreintError(f"table_size: {table_size} given with tf_eval = 'exact', which builds no table "
                          f"(use tf_eval = 'table', or leave table_size out)")
    return v


def _skipping_properties(props):
    """(empty_space_skipping or None: automatic, macro_cell or None: automatic)."""
    skipping = get_bool(props, "empty_space_skipping", True) if "empty_space_skipping" in props else None
    macro_cell = get_int(props, "macro_cell", 0) if "macro_cell" in props else None
    if macro_cell is not None and macro_cell < 1:
        raise PreintError(f"macro_cell: must be >= 1 voxel, got {macro_cell}")
    if macro_cell is not None and macro_cell > MAX_DIMENSION:
        raise PreintError(f"macro_cell: must be <= {MAX_DIMENSION} voxels, got {macro_cell}")
    return skipping, macro_cell


#: The default segment kind, measured (README, "Defaults"; scripts/bench.py --only defaults):
#: with the exact TF, the cells' exact cubic s(t) cut at its control-point crossings
#: ("cubic") for an unlit render, cell-aligned segments ("cells") where lighting,
#: isosurfaces or scattering need per-sample records; "even" with jitter (only even
#: segments have a phase to jitter) and with the N-entry tables (the slides' setting).
DEFAULT_SEGMENTS = "cubic / cells / even"


def _segment_properties(props, tf_eval):
    """(segments or None: the default, decided once the lighting is known; jitter, cubic_parts)."""
    jitter = get_bool(props, "jitter", False)
    # with the exact TF a cubic piece is exact where thin (its parts cut at the crossings and
    # integrated over the cubic itself): more parts change nothing measurable
    parts = get_int(props, "cubic_parts", 1 if tf_eval == "exact" else CUBIC_PARTS, lo=1, hi=MAX_CUBIC_PARTS)
    if "segments" not in props:
        return None, jitter, parts
    segments = get_string(props, "segments", "even")
    if segments not in SEGMENTS:
        raise PreintError(f"segments: unknown value '{segments}' (one of {', '.join(SEGMENTS)})")
    if jitter and not SEGMENTS[segments].jitters:
        raise PreintError(f"jitter: only with segments = 'even' ('{segments}' segments end at the "
                          f"dual grid's faces, not at offsets a jitter could move)")
    return segments, jitter, parts


#: At most this many clip planes (VTK's vtkVolumeMapper takes 6)
MAX_CLIP_PLANES = 6


def _clip_planes(props):
    """((a, b, c, d), ...) from clip_planes = "a b c d ...", world space, keeping
    a x + b y + c z + d >= 0; each normal non-zero, the plane scaled to a unit normal."""
    if "clip_planes" not in props:
        return ()
    text = get_string(props, "clip_planes")
    v = number_list("clip_planes", text, "4 numbers per plane ('a b c d ...')", shown=60)
    if not v or len(v) % 4 or len(v) > 4 * MAX_CLIP_PLANES:
        raise PreintError(f"clip_planes: expected 4 numbers per plane, 1 to {MAX_CLIP_PLANES} planes "
                          f"('a b c d ...'), got {len(v)} numbers")
    planes = []
    for k in range(0, len(v), 4):
        p = np.array(v[k:k + 4])
        if not (np.all(np.isfinite(p)) and np.all(np.abs(p) < 1e30)):     # before the norm overflows
            raise PreintError(f"clip_planes: plane {k // 4} ('{' '.join(f'{x:g}' for x in p)}') must be finite, "
                              f"each number within 1e30")
        scale = float(np.max(np.abs(p[:3])))          # (a norm of 1e-320's square underflows to 0)
        n = scale * float(np.linalg.norm(p[:3] / scale)) if scale > 0 else 0.0
        if n < 1e-30:           # (1e-320 is not zero, but its length underflows the render's float32)
            what = "a zero normal" if not np.any(p[:3]) else \
                f"a normal of length {n:g}, too small to normalise in float32 (give a unit-scale normal)"
            raise PreintError(f"clip_planes: plane {k // 4} has {what} ('{' '.join(f'{x:g}' for x in p)}')")
        planes.append(tuple(float(x) for x in p / n))
    return tuple(planes)


def _blend(props, segments, jitter, shading_model, iso, scatter):
    """The blend mode, and what it cannot be combined with (one line each): it reduces s
    exactly over the cubic pieces, and classifies the statistic once, unlit."""
    name = get_string(props, "blend", "composite")
    if name not in BLENDS:
        raise PreintError(f"blend: unknown mode '{name}' (one of {', '.join(BLENDS)})")
    blend = BLENDS[name]
    if blend.composites:
        return blend
    clash = [name for name, on in (("classification", "classification" in props),
                                   ("segments", segments not in (None, "cubic")), ("jitter", jitter),
                                   ("shading", shading_model != "none"), ("iso_values", iso is not None),
                                   ("scattering", scatter != "none")) if on]
    if clash:
        raise PreintError(f"blend: '{name}' classifies one statistic of the scalar along the ray (exact over "
                          f"the cells' cubic pieces, unlit); it does not take {clash[0]}")
    return blend


def _check_table_budget(kind, table_size, max_table_bytes):
    """Refuse a table over budget before any work starts."""
    n = table_size or 2
    need = tables.table_bytes(kind, n)
    if need > max_table_bytes:
        full = kind == "full2d"
        raise PreintError(
            f"table_size: {'the full 2-D table at %d^2' % n if full else 'a table of %d entries' % n} "
            f"needs {need / 2**20:.0f} MiB, over max_table_mib = {max_table_bytes / 2**20:.0f}; "
            f"lower table_size{' or use classification preint_1d or preint_nosa' if full else ''}")


def _iso_properties(props, step_size):
    """An ``Iso`` from iso_values / iso_opacity, or None."""
    if "iso_values" not in props:
        if "iso_opacity" in props:
            get_float(props, "iso_opacity", 1.0)          # referenced, and checked
            raise PreintError("iso_opacity: given without iso_values")
        return None
    raw = props["iso_values"]
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):     # one value, from Python
        text = repr(float(raw))
    elif not isinstance(raw, str):
        # from Python, values as a Dr.Jit array (mi.Float, a tensor, a vector: load_dict
        # refuses a plain list before the plugin sees it)
        try:
            v = np.asarray(raw, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise PreintError(f"iso_values: expected numbers in [0, 1] (a string 'v1 v2 ...', a number or an "
                              f"array of numbers), got {type(raw).__name__}")
        text = " ".join(repr(float(x)) for x in v[:MAX_ISO_VALUES + 1])
    else:
        text = get_string(props, "iso_values", "")
    values = number_list("iso_values", text, "numbers in [0, 1] (a string 'v1 v2 ...' or one number)", shown=60)
    if not 1 <= len(values) <= MAX_ISO_VALUES:
        raise PreintError(f"iso_values: needs 1 to {MAX_ISO_VALUES} values, got {len(values)}")
    if not all(np.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise PreintError(f"iso_values: each must lie in [0, 1] (normalised scalar), got '{text[:60]}'")
    if any(b <= a for a, b in zip(values, values[1:])):
        raise PreintError(f"iso_values: must be strictly increasing, got '{text[:60]}'")
    opacity = get_float(props, "iso_opacity", 1.0, lo=0.0, hi=1.0)
    # bisection to 1e-3 voxel over a segment of at most step_size voxels
    steps = max(1, int(np.ceil(np.log2(max(step_size, 1e-3) / 1e-3))) + 1)
    return Iso(tuple(values), opacity, steps)


#: What each use of the settings needs, each with the one line a setting that lacks it gets
#: (``require``): the derivative pass's and the bricks'.  What needs the scene as well (its
#: surfaces, the medium) is checked where the scene is.
REQUIREMENTS = {
    "gradients": (
        (lambda st: st.phong is None and st.iso is None,
         lambda st: "shading: gradients are available for unlit renders only (shading 'none', no iso_values)"),
        (lambda st: not st.scattering.scatters,
         lambda st: "scattering: gradients are available without single scattering only"),
        (lambda st: st.blend.differentiable,
         lambda st: f"blend: gradients are available with blend 'composite' only (not '{st.blend.name}')"),
        (lambda st: st.segments.differentiable,
         lambda st: "segments: gradients are available with " +
         " and ".join(repr(k) for k, v in SEGMENTS.items() if v.differentiable) + " segments"),
    ),
    "bricks": (
        (lambda st: not st.scattering.scatters,
         lambda st: "bricks: scattering 'single' is not supported (its shadow rays cross bricks)"),
        (lambda st: st.blend.brickable,
         lambda st: f"bricks: blend '{st.blend.name}' is not supported (composite only)"),
    ),
}


def require(use, settings):
    """Raise the one line of the first requirement of ``use`` the settings do not meet."""
    for holds, message in REQUIREMENTS[use]:
        if not holds(settings):
            raise PreintError(message(settings))
