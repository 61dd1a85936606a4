"""The ``preint`` integrator: front-to-back ray marching through a ``tfmedium``."""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import adjoint, tables
from .classify import MODES, Classifier
from .compositing import AdjointComposite, Composite, to_spectrum
from .errors import PreintError
from .medium import unit_box_interval
from .traversal import MacroGrid, blocks_for
from .props import get_bool, get_float, get_int, get_string
from . import scattering, shading, surfaces
from .volume import MAX_DIMENSION


def background(scene, ray, active):
    """Radiance of the first emitter seen along the ray past null surfaces (the volume's
    bounding cube): an emitting surface behind, or the environment; no ray is traced when
    every shape is a null interface (the usual volume scene)."""
    if surfaces.opaque_surfaces(scene):
        si, _, _ = surfaces.first_surface(scene, ray, active)
        return dr.select(active, si.emitter(scene).eval(si, active), 0.0)
    env = scene.environment()
    if env is None:
        return mi.Spectrum(0.0)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -ray.d
    return dr.select(active, env.eval(si, active), 0.0)


def box_segment(vol, ray, active, t_max=None):
    """(o, w, t0, t1, active, inside): world rays in the volume's unit cube and the part of
    them inside its box (up to ``t_max``), guarded so that nothing wild reaches the lookups.
    A non-finite ray (from a sensor other than the checked camera) is a miss, and a ray that
    misses the box gets [0, 0]: its t1 may be -inf, and a position o + t w with 0 * inf = NaN
    would index the grid and the tables through NaN (Dr.Jit's min/max propagate NaN, so a
    clip does not catch it): a wild read."""
    ray_l = vol.local_ray(ray)
    finite = dr.all(dr.isfinite(ray_l.o) & dr.isfinite(ray_l.d))
    o = dr.select(finite, ray_l.o, 0.0)
    w = dr.select(finite, ray_l.d, mi.Vector3f(0, 0, 1))
    active = mi.Bool(active) & finite
    t0, t1 = unit_box_interval(o, w)
    t0 = dr.maximum(t0, 0.0)
    if t_max is not None:
        t1 = dr.minimum(t1, t_max)
    inside = active & (t1 > t0)
    return o, w, dr.select(inside, t0, 0.0), dr.select(inside, t1, 0.0), active, inside


def find_tfmedium(scene, who):
    """The scene's one tfmedium (duck-typed: plugin classes are rebuilt per variant).

    The shape holding it must cover the medium's box: the ray marcher reads the box, but
    Mitsuba's own integrators see the medium only inside the shape, and a cube placed
    elsewhere would make the two disagree without a word.
    """
    found = []
    for shape in scene.shapes():
        m = shape.interior_medium()
        if m is not None and getattr(m, "is_tfmedium", False) and m not in [f[1] for f in found]:
            found.append((shape, m))
    if len(found) != 1:
        raise PreintError(f"{who}: the scene needs exactly one tfmedium (found {len(found)}); "
                          f"make it the interior medium of a cube with a null BSDF")
    shape, m = found[0]
    kind = shape.class_name() if hasattr(shape, "class_name") else type(shape).__name__
    if kind != "Cube":
        raise PreintError(f"{who}: the tfmedium is held by a {kind.lower()}; it must be the interior "
                          f"medium of a cube (the ray marcher reads the cube's box)")
    bsdf = shape.bsdf()
    if bsdf is None or not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Null):
        raise PreintError(f"{who}: the cube holding the tfmedium needs a null BSDF (<bsdf type=\"null\"/>), "
                          f"got {bsdf.class_name() if bsdf is not None and hasattr(bsdf, 'class_name') else bsdf}")
    sb, mb = shape.bbox(), m.bbox
    if not all(np.isfinite(float(v[k])) for v in (sb.min, sb.max) for k in range(3)):
        raise PreintError(f"{who}: the cube holding the tfmedium has a NaN or infinite to_world")
    tol = 1e-4 * max(float(dr.max(mb.extents())), 1e-6)
    if float(dr.max(dr.abs(sb.min - mb.min))) > tol or float(dr.max(dr.abs(sb.max - mb.max))) > tol:
        fmt = lambda b: "[" + ", ".join(f"{float(b.min[k]):.4g}..{float(b.max[k]):.4g}" for k in range(3)) + "]"
        raise PreintError(f"{who}: the shape holding the tfmedium spans {fmt(sb)} but the medium's box "
                          f"spans {fmt(mb)}; give the cube a to_world that maps [-1, 1]^3 onto the box "
                          f"(XML applies transforms in order: scale 0.5, then translate 0.5, then the box)")
    return m


#: Samples per wavefront: more are rendered in several passes (each of whole samples per
#: pixel), so that memory stays bounded whatever the film size and spp.
MAX_LANES = 1 << 24
#: Segments along the box diagonal: the march's float32 sample index stays exact, and
#: the loop bounded.
MAX_SEGMENTS = 1 << 22
#: Smallest step in voxels: below it float32 compositing of ~1e-5 opacities drifts
#: (a constant volume came out 0.5 % brighter than light allows at 1e-4).
MIN_STEP = 1.0 / 256
#: Automatic empty-space skipping: on when at least this fraction of the macro cells is
#: empty for the TF.  Measured (bench ``ess_auto``): nothing empty, skipping costs 13-15 %
#: of a frame; 72 % empty (CT head, comb TF) it gains 1.7x, 89 % (bone only) 2.6x.
AUTO_EMPTY_FRACTION = 0.25


#: Shadow-ray steps a camera ray may take with shadows="rays" (segments squared)
MAX_SHADOW_STEPS = float(1 << 28)
#: Isosurfaces a render may hold (each costs a test per segment)
MAX_ISO_VALUES = 16
#: Where segments end: ``even`` every step_size along the ray; ``cells`` at the ray's
#: crossings of the dual grid's faces (the planes through the voxel centres, where the
#: trilinear field kinks), cells longer than a step split evenly.
SEGMENTS = ("even", "cells", "cubic")
#: segments="cubic": every cell piece is pre-integrated as this many linear parts of the
#: exact cubic s(t) that the cell's 8 voxels give along the ray (one fetch a piece).  A
#: part's error falls as 1 / K^2 and its cost is a table lookup: at 8 (parts of 1/8 voxel
#: at one voxel's step) preint_1d's error on the comb TF is 0.0002-0.0005 on the CT head
#: and the walnut in perspective, a frame 1.5x that at 4 (scripts/bench.py --only quality)
CUBIC_PARTS = 8
#: Within this much of a face (texel-centre units) a point counts as on it: the next face
#: is then the one after, so a step always advances by nearly a whole cell or a piece.
FACE_EPS = 1e-4


class PreintIntegrator(mi.ad.integrators.common.RBIntegrator):
    r"""
    .. _integrator-preint:

    Emission-absorption ray marcher with pre-integration (:monosp:`preint`)
    ------------------------------------------------------------------------

    .. pluginparameters::

     * - classification
       - |string|
       - ``post``, ``pre``, ``preint`` (full 2-D table, self-attenuation), ``preint_nosa``
         (integral functions, no self-attenuation), ``preint_1d`` (the 1-D arithmetic-mean
         table). (Default: ``preint``)
     * - step_size
       - |float|
       - Segment length in voxel lengths (of the smallest voxel edge). (Default: 1)
     * - table_size
       - |int|
       - Entries per TF axis of every table. (Default: automatic per TF: the smallest power
         of two from 256 whose entries keep the TF's extinction integral to 1 %, within
         ``max_table_mib`` -- a TF with narrow peaks gets a finer table)
     * - ert_threshold
       - |float|
       - Transmittance below which a ray stops; 0 disables early ray termination.
         (Default: 1e-3)
     * - empty_space_skipping
       - |bool|
       - Skip macro cells of ``macro_cell`` voxels whose scalar range has zero extinction
         (exact: only zero contributions are skipped). (Default: automatic, on when at least
         a quarter of the cells is empty for the TF: with nothing to skip it costs ~15 %)
     * - macro_cell
       - |int|
       - Macro cell edge in voxels (of the smallest voxel edge; an anisotropic volume's
         cells hold fewer of its longer voxels). (Default: 2, doubled until the grid has
         at most 2^21 cells)
     * - segments
       - |string|
       - ``even``: segments of ``step_size`` from the ray's entry; ``cells``: segments end
         where the ray crosses a face of the dual grid (the planes through voxel centres,
         where the trilinear scalar kinks), so that s is smooth within each segment; a
         cell piece longer than ``step_size`` splits into equal pieces; ``cubic``: the pieces
         of ``cells``, each from the exact cubic s(t) of its cell's 8 voxels (one fetch a
         piece), pre-integrated as 8 linear parts (unlit; no gradients). (Default: even)
     * - jitter
       - |bool|
       - Offset each ray's samples by a random fraction of a step: slicing artefacts become
         noise. (Default: false)
     * - shading
       - |string|
       - ``none`` or ``phong``: Blinn-Phong local illumination by the scene's delta emitters
         (``directional``, ``point``, ``spot``) with the normalised gradient of the trilinear
         scalar, VTK's ``vtkVolumeProperty`` model (see ``shading.py``); pre-integrated modes
         interpolate the lighting along a segment (front- and back-weighted tables), ``post``
         and ``pre`` shade each sample. No shadows. (Default: none)
     * - ambient, diffuse, specular, specular_power
       - |float|
       - The Phong coefficients. (Default: VTK's, 0.1, 0.7, 0.2, 10)
     * - iso_values
       - |string|
       - Isosurfaces at these normalised scalars ("v1 v2 ...", increasing, in [0, 1], at most
         16): pre-integrated isosurfaces (a crossing found from (s_f, s_b) at any step, the
         hit refined on the trilinear field to 1e-3 voxel), shaded by the scene's delta
         emitters with the Phong coefficients, coloured by the TF at the iso value,
         composited with the volume in depth order. (Default: none)
     * - iso_opacity
       - |float|
       - Opacity of the isosurfaces, in [0, 1]. (Default: 1)
     * - scattering
       - |string|
       - ``none`` or ``single``: with a TF ``albedo``, the light of the scene's delta emitters
         scattered once towards the eye (the medium's phase function), with volumetric
         shadows (a shadow ray per sample through the same march), pre-integrated along each
         segment like the lighting (``scattering.py``). (Default: none)
     * - shadows
       - |string|
       - How single scattering finds the transmittance to a light: ``grid`` (a light-
         transmittance grid at voxel centres, at most 128 an axis, rebuilt when the light, TF
         or data change) or ``rays`` (a shadow ray per sample). (Default: grid)
     * - emission
       - |bool|
       - false leaves the TF's emission out: T L_bg (what ``volpath`` renders for a pure
         absorber), plus surfaces and scattered light where the scene has them (what
         ``volpath`` renders for the same medium). (Default: true)
     * - max_table_mib
       - |float|
       - Memory budget of one classification table in MiB; the full 2-D table is kept
         twice (each entry beside its neighbour, a faster lookup) when that fits.
         (Default: 256)

    Differentiable (``mi.render(scene, params)``, ``dr.backward``, ``dr.forward``) with respect
    to the medium's ``tf_color``, ``tf_extinction``, ``extinction_scale`` and ``data`` in every
    classification, unlit and without scattering or opaque surfaces: the derivative pass
    replays the march (``compositing.py``) and chains the tables to the parameters
    (``adjoint.py``); its memory does not grow with the number of steps.

    With an ``rgba`` film, alpha is 1 - T, the volume's opacity along the pixel's rays, so
    that the image composites over others.  More than 2^24 samples (pixels x spp) are
    rendered in passes of whole samples per pixel.  A render whose image holds a NaN or
    infinite pixel raises instead of returning it.

    Renders I = int kappa c exp(-int kappa) + T L_bg through the scene's ``tfmedium``
    (one per scene), where L_bg is what the scene's emitters show behind the volume
    (``null``-BSDF surfaces are passed through; a ``constant`` emitter gives T L_bg).
    Samples lie at lambda_0 + i d from the ray's entry into the volume box; the last,
    partial segment is rescaled as the design page says.  The march stops at the first
    opaque (non-null) surface, which adds its emission and one emitter sample of direct
    light through its BSDF, the shadow ray attenuated by the volume (``surfaces.py``);
    surfaces get direct light only.

    .. tabs::
        .. code-tab:: xml

            <integrator type="preint">
                <string name="classification" value="preint"/>
                <float name="step_size" value="1"/>
            </integrator>
    """

    def __init__(self, props):
        # CppADIntegrator's, not ADIntegrator's: that one reads max_depth / rr_depth,
        # which mean nothing here and must stay "unreferenced" when given
        mi.CppADIntegrator.__init__(self, props)
        self.mode = get_string(props, "classification", "preint")
        if self.mode not in MODES:
            raise PreintError(f"classification: unknown mode '{self.mode}' "
                              f"(one of {', '.join(MODES)})")
        if "step_size" in props:
            step = get_float(props, "step_size", 1.0)
            if not step > 0:   # the historical message, kept: tests and users grep for it
                raise PreintError(f"step_size: must be > 0 (in voxel lengths), got {step:g}")
        self.step_size = get_float(props, "step_size", 1.0, lo=MIN_STEP)
        self.max_table_bytes = int(get_float(props, "max_table_mib", tables.DEFAULT_MAX_TABLE_BYTES / 2**20,
                                             lo=0.0, hi=2**20, lo_open=True) * 2**20)
        # None: automatic, per TF (tables.auto_size)
        self.table_size = get_int(props, "table_size", 256, hi=tables.MAX_TABLE_SIZE) if "table_size" in props else None
        if self.table_size is not None and self.table_size < 2:
            raise PreintError(f"table_size: needs at least 2 entries, got {self.table_size}")
        self.ert_threshold = get_float(props, "ert_threshold", 1e-3)
        if not 0 <= self.ert_threshold < 1:
            raise PreintError(f"ert_threshold: must lie in [0, 1), got {self.ert_threshold:g}")
        self.emission = get_bool(props, "emission", True)
        # None: decide per volume and TF (skipping costs ~15 % where nothing is empty)
        self.skipping = get_bool(props, "empty_space_skipping", True) if "empty_space_skipping" in props else None
        self.macro_cell = get_int(props, "macro_cell", 0) if "macro_cell" in props else None
        if self.macro_cell is not None and self.macro_cell < 1:
            raise PreintError(f"macro_cell: must be >= 1 voxel, got {self.macro_cell}")
        if self.macro_cell is not None and self.macro_cell > MAX_DIMENSION:
            raise PreintError(f"macro_cell: must be <= {MAX_DIMENSION} voxels, got {self.macro_cell}")
        self.jitter = get_bool(props, "jitter", False)
        self.segments = get_string(props, "segments", "even")
        self.cubic_parts = CUBIC_PARTS    # (an attribute: the benchmark weighs other counts)
        if self.segments not in SEGMENTS:
            raise PreintError(f"segments: unknown value '{self.segments}' (one of {', '.join(SEGMENTS)})")
        if self.segments != "even" and self.jitter:
            raise PreintError("jitter: only with segments = 'even' (cell-aligned segments end at the "
                              "dual grid's faces, not at offsets a jitter could move)")
        self.shading = shading.check(get_string(props, "shading", "none"))
        coefficients = shading.read_properties(props) \
            if self.shading == "phong" or "iso_values" in props else tuple(shading.DEFAULTS.values())
        self.phong = coefficients if self.shading == "phong" else None       # the volume's lighting
        self.surface_phong = coefficients                                    # the isosurfaces'

        self.iso = self._iso_properties(props)
        self.scattering = get_string(props, "scattering", "none")
        if self.scattering not in scattering.SCATTERING:
            raise PreintError(f"scattering: unknown model '{self.scattering}' (one of {', '.join(scattering.SCATTERING)})")
        self.shadows = get_string(props, "shadows", "grid") if self.scattering == "single" else "grid"
        if self.shadows not in scattering.SHADOWS:
            raise PreintError(f"shadows: unknown value '{self.shadows}' (one of {', '.join(scattering.SHADOWS)})")
        if self.segments == "cubic" and (self.shading != "none" or self.iso is not None or self.scattering != "none"):
            raise PreintError("segments: 'cubic' renders the unlit volume (no shading, iso_values or "
                              "scattering); use 'cells'")
        self._grids = {}                                 # light-transmittance grids by what they depend on
        self.count_fetches = False    # diagnostics (bench): volume fetches per ray in last_fetches
        self.last_fetches = None
        self.progress = None          # callable(fraction done), set by the CLI for long renders
        self.grid = None
        self.use_grid = False                            # skipping in this render (auto: decided)
        kind = {"preint": "full2d"}.get(self.mode, "tf")
        need = tables.table_bytes(kind, self.table_size or 2)
        if need > self.max_table_bytes:   # refuse a table over budget before any work starts
            raise PreintError(
                f"table_size: {'the full 2-D table at %d^2' % self.table_size if kind == 'full2d' else 'a table of %d entries' % self.table_size} "
                f"needs {need / 2**20:.0f} MiB, over max_table_mib = {self.max_table_bytes / 2**20:.0f}; "
                f"lower table_size{' or use classification preint_1d or preint_nosa' if kind == 'full2d' else ''}")
        if not (mi.is_rgb or mi.is_monochromatic) or mi.is_polarized:
            raise PreintError(f"preint: variant '{mi.variant()}' is not supported (use an RGB or mono variant)")
        self._classifier = None                          # (key, Classifier)
        self._primal = None                              # (key, L per sample) for a derivative pass
        self.lit = False                                 # this render shades with the gradient
        self._grid_key = self._flags_key = None          # what the macro grid was built for

    def _iso_properties(self, props):
        """(values, opacity, bisection steps) from iso_values / iso_opacity, or None."""
        if "iso_values" not in props:
            if "iso_opacity" in props:
                get_float(props, "iso_opacity", 1.0)          # referenced, and checked
                raise PreintError("iso_opacity: given without iso_values")
            return None
        text = get_string(props, "iso_values", "")
        try:
            values = [float(v) for v in text.replace(",", " ").split()]
        except ValueError:
            raise PreintError(f"iso_values: expected numbers in [0, 1], got '{text[:60]}'")
        if not 1 <= len(values) <= MAX_ISO_VALUES:
            raise PreintError(f"iso_values: needs 1 to {MAX_ISO_VALUES} values, got {len(values)}")
        if not all(np.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
            raise PreintError(f"iso_values: each must lie in [0, 1] (normalised scalar), got '{text[:60]}'")
        if any(b <= a for a, b in zip(values, values[1:])):
            raise PreintError(f"iso_values: must be strictly increasing, got '{text[:60]}'")
        opacity = get_float(props, "iso_opacity", 1.0, lo=0.0, hi=1.0)
        # bisection to 1e-3 voxel over a segment of at most step_size voxels
        steps = max(1, int(np.ceil(np.log2(max(self.step_size, 1e-3) / 1e-3))) + 1)
        return tuple(values), opacity, steps

    # -- scene set-up (Python level, once per render) ---------------------------
    def classifier(self, medium, octants=range(8), ad=None):
        """The classifier (tables) and macro grid for this medium, rebuilt only when the
        content they depend on changed: the TF (and for ``pre`` the voxels) for the
        tables, the voxels for the grid's min/max, both for its empty flags.  ``ad``: an
        ``adjoint.DiffTables``: a classifier of its leaves for a derivative pass (not kept),
        skipping off when the TF's extinction is differentiated (see adjoint.py)."""
        # cubic: the tables are for the parts (a step's piece is CUBIC_PARTS of them)
        d = self.step_size * medium.voxel_size / (self.cubic_parts if self.segments == "cubic" else 1)
        n = self.table_size or tables.auto_size(medium.tf, "full2d" if self.mode == "preint" else "tf",
                                                self.max_table_bytes)
        scatter = self.scattering == "single" and medium.tf.scatters
        if self.scattering == "single" and not scatter:
            scattering.warn_once(("albedo", medium.tf.key), "scattering: the TF's albedo is zero everywhere; "
                                 "single scattering adds nothing (give the TF an 'albedo')")
        cubic = self.segments == "cubic"
        key = (medium.tf.key, self.mode, n, d, self.lit, self.iso, scatter, cubic,
               medium.data_key if self.mode == "pre" else None)
        if self._classifier is None or self._classifier[0] != key:
            self._classifier = (key, Classifier(self.mode, medium, n, d,
                                                self.max_table_bytes, lit=self.lit or self.iso is not None,
                                                iso=self.iso, scatter=scatter, cubic=cubic))
        self.use_grid = False
        if self.skipping is not False:
            grid_key = (medium.data_key, self.macro_cell, medium.voxel_edges)
            if self.grid is None or self._grid_key != grid_key:
                block = blocks_for(medium.voxel_edges, self.macro_cell, medium.scalar.shape)
                self.grid, self._grid_key, self._flags_key = MacroGrid(medium.scalar, block), grid_key, None
            if self._flags_key != (key, tuple(octants)):   # re-derive the empty cells (the
                self.grid.classify(self._classifier[1].positive_bins, octants)   # grid keeps what holds)
                self._flags_key = (key, tuple(octants))
            self.use_grid = self.skipping or self.grid.empty_fraction >= AUTO_EMPTY_FRACTION
        if ad is not None:
            self.use_grid = self.use_grid and "tf_extinction" not in ad.wrt
            return Classifier(self.mode, medium, n, d, self.max_table_bytes, ad=ad)
        return self._classifier[1]

    @staticmethod
    def corner_rays(sensor, vol):
        """Local (directions, origins), each (3, 5), of the rays through the film's corners
        and centre."""
        corners = mi.Point2f([0.0, 1.0, 0.0, 1.0, 0.5], [0.0, 0.0, 1.0, 1.0, 0.5])
        ray, _ = sensor.sample_ray(0.0, 0.5, corners, mi.Point2f(0.5))
        ray_l = vol.local_ray(ray)
        dr.eval(ray_l.d, ray_l.o)                      # one kernel, one wait
        return np.array(ray_l.d), np.array(ray_l.o)

    @staticmethod
    def ray_octants(sensor, w):
        """The ray octants (in the volume's cell axes) of a perspective or orthographic camera
        whose corner rays have local directions ``w`` (3, 5): each direction component is
        affine over the film before normalisation, so the film's corners bound its signs.
        Other sensors: all eight."""
        if sensor.class_name() not in ("PerspectiveCamera", "OrthographicCamera"):
            return tuple(range(8))
        signs = [sorted({int(v < 0) for v in w[k]}) for k in range(3)]
        return tuple(sorted(x | y << 1 | z << 2 for x in signs[0] for y in signs[1] for z in signs[2]))

    def check_render(self, scene, sensor, spp):
        """Everything a render will spend, checked before it starts: (medium, spp, the
        ray octants that occur)."""
        vol = find_tfmedium(scene, "preint")
        film = sensor.film()
        spp = spp or sensor.sampler().sample_count()
        if spp < 1:
            raise PreintError(f"sample_count: the sampler takes {spp} samples per pixel; needs >= 1")
        size = film.crop_size()
        pixels = int(size[0]) * int(size[1])
        if pixels < 1:
            raise PreintError(f"film: {int(size[0])} x {int(size[1])} pixels; width and height must be >= 1")
        if pixels > MAX_LANES:
            raise PreintError(f"film: {int(size[0])} x {int(size[1])} = {pixels} pixels, over {MAX_LANES} "
                              f"(2^24) that one pass renders; lower width / height")
        if spp > 1 << 20:
            raise PreintError(f"spp: {spp} samples per pixel, over {1 << 20}")
        d, o = self.corner_rays(sensor, vol)
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(o))):
            raise PreintError("sensor: the camera's rays are NaN or infinite (a degenerate to_world, e.g. "
                              "a look_at whose up is parallel to the view direction)")
        # segments per ray along the box's diagonal, in steps of the smallest voxel edge
        diag = float(dr.norm(vol.bbox.extents())) / (self.step_size * vol.voxel_size)
        if diag > MAX_SEGMENTS:
            raise PreintError(f"step_size: {self.step_size:g} voxels gives {diag:.3g} segments along the "
                              f"volume's diagonal, over {MAX_SEGMENTS}; use a larger step_size")
        if self.scattering == "single" and self.shadows == "rays" and diag * diag > MAX_SHADOW_STEPS:
            raise PreintError(f"shadows: 'rays' marches a shadow ray at each of {diag:.3g} samples along the "
                              f"volume's diagonal, {diag * diag:.3g} steps a ray, over {MAX_SHADOW_STEPS:.3g}; "
                              f"use shadows 'grid' or a larger step_size")
        return vol, spp, self.ray_octants(sensor, d)

    # -- rendering -----------------------------------------------------------
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """ADIntegrator.render, but alpha is the volume's opacity 1 - T, work is checked
        before it starts, large sample counts run in passes, and a non-finite image raises."""
        if not develop:
            raise PreintError("develop: the preint integrator returns developed images only")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        vol, spp, octants = self.check_render(scene, sensor, spp)
        keep = bool(adjoint.wanted(vol)) and spp * int(dr.prod(sensor.film().crop_size())) <= MAX_LANES
        if keep:                               # a derivative pass will follow: refuse it now
            adjoint.check_integrator(self, scene)
        self._primal = None
        if surfaces.opaque_surfaces(scene):
            octants = tuple(range(8))          # shadow rays go every way
        film = sensor.film()
        pixels = int(dr.prod(film.crop_size()))
        per_pass = max(1, min(spp, MAX_LANES // pixels))
        direct = spp == 1 and self.one_pixel_a_sample(film)      # one pass, each sample its pixel
        with dr.suspend_grad():
            block = None
            done = 0
            while done < spp:
                k = min(per_pass, spp - done)
                sampler, k = self.prepare(sensor=sensor, seed=mi.sample_tea_32(seed, done)[0] if done else seed,
                                          spp=k, aovs=self.aov_names())
                if block is None and not direct:
                    block = film.create_block()
                    block.set_coalesce(block.coalesce() and k >= 4)
                ray, weight, pos = self.sample_rays(scene, sensor, sampler)
                u = sampler.next_1d() if self.jitter else None
                L, T = self.radiance_in_chunks(scene, sampler, ray, u, octants, vol, done / spp, k / spp)
                if keep:                   # a derivative pass follows: it needs L per sample
                    self._primal = (self._primal_key(scene, sensor, seed, spp), mi.Ray3f(ray.o, ray.d), L)
                if direct:
                    block = self.block_of(film, L * weight, 1.0 - T)
                else:
                    mi.ad.integrators.common.ADIntegrator._splat_to_block(
                        block, film, pos, value=L * weight, weight=1.0, alpha=1.0 - T,
                        aovs=[], wavelengths=ray.wavelengths)
                done += k
                if done < spp:
                    dr.eval(block.tensor())
                del sampler, ray, weight, pos, L, T, u
            film.put_block(block)
            img = film.develop()
            bad = int(np.count_nonzero(~np.isfinite(np.asarray(img))))
            if bad:
                raise PreintError(f"render: {bad} image value(s) are NaN or infinite; the radiance of an "
                                  f"emitter or surface behind the volume is the likely cause")
            return img

    #: A render of more ray steps than this reports progress (when ``progress`` is set) in
    #: chunks of about PROGRESS_CHUNK steps: ~1e9 steps take a second here.
    PROGRESS_WORK = 1 << 32
    PROGRESS_CHUNK = 1 << 30

    def radiance_in_chunks(self, scene, sampler, ray, u, octants, vol, start, share):
        """radiance() of every lane; with a ``progress`` callback (set by the CLI) and much
        work, lane ranges are marched one after another and progress reported as the
        fraction of the render done.  The rays and jitter are drawn once, before, so every
        lane's samples and its arithmetic are those of one wavefront: the image is the same
        bits."""
        n = dr.width(ray.o)
        steps = float(dr.norm(vol.bbox.extents())) / (self.step_size * vol.voxel_size)
        chunks = min(64, int(np.ceil(n * steps / self.PROGRESS_CHUNK)))
        if self.progress is None or n * steps <= self.PROGRESS_WORK or chunks < 2:
            return self.radiance(scene, sampler, ray, mi.Bool(True), octants, u)
        dr.eval(ray, u)
        L, T = dr.zeros(mi.Spectrum, n), dr.zeros(mi.Float, n)
        bounds = np.linspace(0, n, chunks + 1).astype(np.int64)
        for j in range(chunks):
            idx = dr.arange(mi.UInt32, int(bounds[j]), int(bounds[j + 1]))
            L_j, T_j = self.radiance(scene, sampler, dr.gather(type(ray), ray, idx), mi.Bool(True), octants,
                                     None if u is None else dr.gather(mi.Float, u, idx))
            dr.scatter(L, L_j, idx)
            dr.scatter(T, T_j, idx)
            dr.eval(L, T)
            self.progress(start + share * (j + 1) / chunks)
        return L, T

    def derivative_rays(self, scene, sensor, seed, spp):
        """What a derivative pass needs, checked before it starts, and its samples:
        (sensor, film, sampler, spp, rays, weights, film positions)."""
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        vol, spp_checked, _ = self.check_render(scene, sensor, spp)
        adjoint.check_integrator(self, scene)
        pixels = int(dr.prod(sensor.film().crop_size()))
        if pixels * spp_checked > MAX_LANES:
            raise PreintError(f"spp: a derivative pass renders {pixels} pixels x {spp_checked} spp in one pass, over "
                              f"{MAX_LANES} (2^24) samples; lower spp or the film size")
        adjoint.wanted(vol)                    # names a parameter that cannot be differentiated
        sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
        ray, weight, pos = self.sample_rays(scene, sensor, sampler)
        return sensor, sensor.film(), sampler, spp, ray, weight, pos

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        """The image's tangent (RBIntegrator.render_forward, checked first, the primal
        radiance taken from the render just before when it is the same one)."""
        with dr.suspend_grad():
            sensor, film, sampler, spp, ray, weight, pos = self.derivative_rays(scene, sensor, seed, spp)
            L = self._primal_radiance(scene, sensor, seed, spp, sampler, ray)
            δL, valid, _, _ = self.sample(dr.ADMode.Forward, scene, sampler, ray, state_in=L)
            return self.develop(film, pos, ray, δL * weight, dr.select(valid, 1.0, 0.0),
                                direct=spp == 1 and self.one_pixel_a_sample(film))

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        """Gradients into the parameters (RBIntegrator.render_backward, checked first, the
        primal radiance taken from the render just before when it is the same one)."""
        with dr.suspend_grad():
            sensor, film, sampler, spp, ray, weight, pos = self.derivative_rays(scene, sensor, seed, spp)
            if spp == 1 and mi.is_rgb and self.one_pixel_a_sample(film):
                # each sample is its pixel: δL is the image gradient there (develop divides
                # by the weight 1; the alpha channel is not differentiated, as below)
                g, channels = grad_in.array, grad_in.shape[2]
                i = dr.arange(mi.UInt32, dr.width(ray)) * channels
                δL = mi.Spectrum(dr.gather(mi.Float, g, i), dr.gather(mi.Float, g, i + 1),
                                 dr.gather(mi.Float, g, i + 2)) * weight
            else:
                with dr.resume_grad():        # δL: the image gradient through the film's splatting
                    L = dr.full(mi.Spectrum, 1.0, dr.width(ray))
                    dr.enable_grad(L)
                    image = self.develop(film, pos, ray, L * weight, 1.0)
                    dr.set_grad(image, grad_in)
                    dr.enqueue(dr.ADMode.Backward, image)
                    dr.traverse(dr.ADMode.Backward)
                    δL = dr.grad(L)
                film.clear()
            L = self._primal_radiance(scene, sensor, seed, spp, sampler, ray)
            self.sample(dr.ADMode.Backward, scene, sampler, ray, δL=δL, state_in=L)
            dr.eval()

    @staticmethod
    def one_pixel_a_sample(film):
        """Does every sample of a one-sample-a-pixel render land in its own pixel, whole?
        (A box filter of radius 1/2, no border: the film's splat is then a permutation.)"""
        rfilter = film.rfilter()
        return (rfilter.class_name() == "BoxFilter" and rfilter.border_size() == 0 and not film.sample_border()
                and not mi.has_flag(film.flags(), mi.FilmFlags.Special) and not mi.is_spectral
                and not mi.is_polarized)

    @staticmethod
    def block_of(film, value, alpha):
        """The film's image block of one sample a pixel, in sample_rays' pixel order, written
        as it is: the same values as _splat_to_block's, without its scatter-add (for each
        thread a copy of the block, then their sum: 1.5 ms of a 17 ms frame at 512^2)."""
        rgb = mi.Color3f(value.x) if mi.is_monochromatic else value
        channels = [rgb.x, rgb.y, rgb.z] + ([alpha] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else [])
        channels.append(dr.full(mi.Float, 1.0, dr.width(alpha)))        # the filter's weight
        w, h = film.crop_size()
        data = dr.ravel(mi.ArrayXf(channels))
        return mi.ImageBlock(mi.TensorXf(data, shape=(int(h), int(w), len(channels))), film.crop_offset(),
                             film.rfilter())

    @classmethod
    def develop(cls, film, pos, ray, value, alpha, direct=False):
        """The image of one pass of samples: Mitsuba's splatting through the film's filter,
        or with ``direct`` (one sample a pixel, ``one_pixel_a_sample``) the block as it is."""
        if direct:
            block = cls.block_of(film, value, alpha)
        else:
            block = film.create_block()
            mi.ad.integrators.common.ADIntegrator._splat_to_block(
                block, film, pos, value=value, weight=1.0, alpha=alpha, aovs=[], wavelengths=ray.wavelengths)
        film.put_block(block)
        return film.develop()

    def _primal_key(self, scene, sensor, seed, spp):
        vol = find_tfmedium(scene, "preint")
        return (id(scene), id(sensor), int(seed) if self.jitter else None, spp, vol.tf.key, vol.data_key)

    def _primal_radiance(self, scene, sensor, seed, spp, sampler, ray):
        """L per sample: kept from the render just before when it marched the same rays
        (mi.render draws the derivative pass's samples with another seed: with a
        deterministic sampler -- stratified, no jitter -- they are the same rays), else
        marched again (on a clone of the sampler: the same samples as the replay)."""
        kept, self._primal = self._primal, None
        if kept is not None and kept[0] == self._primal_key(scene, sensor, seed, spp) \
                and dr.width(kept[1].o) == dr.width(ray.o) \
                and bool(dr.all(dr.all((kept[1].o == ray.o) & (kept[1].d == ray.d)), axis=None)):
            return kept[2]
        return self.sample(dr.ADMode.Primal, scene, sampler.clone(), ray)[0]

    def sample(self, mode, scene, sampler, ray, δL=None, state_in=None, active=True, **kwargs):
        """RBIntegrator's interface: (L or its tangent, valid, aovs, state).  Primal: the
        state is L itself; Backward / Forward replay the march (compositing.py) through the
        leaves of an ``adjoint.DiffTables``, then chain them to the parameters."""
        if mode == dr.ADMode.Primal:
            L, _ = self.radiance(scene, sampler, ray, active)
            return L, mi.Bool(active), [], L
        vol = find_tfmedium(scene, "preint")
        adjoint.check_integrator(self, scene)
        ad = adjoint.DiffTables(vol, adjoint.wanted(vol), self.mode)
        backward = mode == dr.ADMode.Backward
        acc = AdjointComposite.of(mode)(R=mi.Spectrum(state_in), δL=mi.Spectrum(δL) if backward else None)
        with ad:
            with dr.resume_grad():        # the textures over the leaves keep their AD links
                cls = self.classifier(vol, ad=ad)
            if not backward:
                ad.forward()
            L, _, acc = self.radiance(scene, sampler, ray, active, cls=cls, acc=acc)
        if backward:
            ad.backward()
            return L, mi.Bool(active), [], None
        return acc.δL, mi.Bool(active), [], None

    # -- per ray -------------------------------------------------------------
    def radiance(self, scene, sampler, ray, active, octants=range(8), u=None, cls=None, acc=None):
        """(L, T): radiance along the rays, and the volume's transmittance along them;
        ``octants``: the ray octants that can occur (empty-space skipping derives those);
        ``u``: the jitter offsets, drawn from the sampler when not given.  A derivative
        pass gives its classifier ``cls`` and compositor ``acc`` and gets (L, T, acc)."""
        vol = find_tfmedium(scene, "preint")
        # lighting needs the gradient only with diffuse or specular light from a delta
        # emitter; otherwise shading is the ambient factor alone (the same image, scaled)
        ambient = 1.0
        self.lit = False
        if self.phong is not None:
            ka, kd, ks, _ = self.phong
            self.lit = (kd > 0 or ks > 0) and bool(shading.delta_emitters(scene))
            ambient = 1.0 if self.lit else ka
        adjoint_pass = acc is not None
        cls = cls or self.classifier(vol, octants)
        # isosurfaces are shaded whether or not the volume is (VTK's coefficients by default)
        scatter = cls.scatter is not None
        cls.shader = shading.Shader(scene, vol, self.surface_phong, ray) if (self.lit or self.iso or scatter) else None
        cls.volume_lit = self.lit
        cls.emission = self.emission
        shadow = lambda o, d, dist, a: self.shadow_transmittance(cls, vol, o, d, dist, a)
        cls.in_scatter = scattering.InScatter(scene, vol, ray, shadow, self.light_grids(scene, vol, cls, shadow)) \
            if scatter else None
        if cls.shader is not None:        # the volume's own factor goes into the records
            cls.ambient, ambient = (1.0 if self.lit else ambient), 1.0
        opaque = surfaces.opaque_surfaces(scene)
        t_s = None
        if opaque:                    # the march stops at the first opaque surface
            finite = dr.all(dr.isfinite(ray.o) & dr.isfinite(ray.d))
            si, hit, t_s = surfaces.first_surface(scene, ray, mi.Bool(active) & finite)
        o_l, w_l, t0, t1, active, inside = box_segment(vol, ray, active, t_s)
        cls.ray_local = (o_l, w_l)
        if u is None:
            u = sampler.next_1d(active) if self.jitter else mi.Float(1.0)
        acc = self.composite(cls, vol, o_l, w_l, t0, t1, inside, u, acc)
        C, T = acc.C, acc.T
        cls.shader = cls.ray_local = cls.in_scatter = None
        if opaque:
            L_s = surfaces.direct_light(scene, si, hit, sampler.next_2d(active), shadow)
            L = T * dr.select(hit, L_s, si.emitter(scene).eval(si, active & ~hit))
        else:
            L = T * background(scene, ray, active)
        if self.emission or scatter:       # (the classifier left the emission out if it is off)
            L += to_spectrum(C * ambient if ambient != 1.0 else C)
        return (L, T, acc) if adjoint_pass else (L, T)

    def light_grids(self, scene, vol, cls, shadow):
        """Per delta light its transmittance grid (shadows="grid"), rebuilt only when the
        light, the TF, the data or the step changed; None for shadow rays per sample."""
        if self.shadows != "grid":
            return None
        grids = []
        for emitter in shading.delta_emitters(scene):
            key = (scattering.light_key(emitter), vol.tf.key, vol.data_key, cls.d, self.segments)
            if key not in self._grids:
                if len(self._grids) >= 8:
                    self._grids.clear()
                self._grids[key] = scattering.transmittance_grid(scene, vol, emitter, shadow)
            grids.append(self._grids[key])
        return grids

    def shadow_transmittance(self, cls, vol, o, d, dist, active):
        """The volume's transmittance along world segments o + t d, t in [0, dist]: the
        march with emission, lighting and jitter off (its colour is not used)."""
        o_l, w_l, t0, t1, _, inside = box_segment(vol, mi.Ray3f(o, d), active, dist)
        shader, jitter = cls.shader, self.jitter
        cls.shader, self.jitter = None, False
        try:
            T = self.composite(cls, vol, o_l, w_l, t0, t1, inside, mi.Float(1.0)).T
        finally:
            cls.shader, self.jitter = shader, jitter
        return dr.select(inside, T, 1.0)

    def composite(self, cls, vol, o, w, t0, t1, active, u, acc=None):
        """The compositor (C, T) along o + t w over [t0, t1], with the segments the
        integrator uses; ``acc``: the compositor to use (compositing.py; a fresh primal one)."""
        acc = Composite() if acc is None else acc
        if self.segments == "cubic" and cls.shader is None:     # (shadow rays of surfaces: cells)
            return self.march_cubic(cls, vol, o, w, t0, t1, active, acc)
        if self.segments != "even":
            return self.march_cells(cls, vol, o, w, t0, t1, active, acc)
        return self.march(cls, o, w, t0, t1, active, u, acc)

    @dr.syntax
    def march(self, cls, o, w, t0, t1, active, u, acc):
        """Front-to-back compositing of segments [lambda_i, lambda_i+1] along o + t w.

        lambda_0 = t0, lambda_k = t0 + (k + u - 1) d (u = 1 without jitter).  Whole
        segments of length d run in the loop (tables hold exactly them); a jittered
        ray's first segment and every ray's last one are partial and rescaled.  With a
        macro grid, a front sample in an empty cell jumps to the last sample position
        inside the largest empty cube of cells that starts there and grows the ray's way
        (``MacroGrid.cell``), so every sample taken lies where it would lie without
        skipping, only zeros are skipped, and a run of empty space costs one iteration
        or a few, not one per cell.
        """
        d = cls.d
        ert = self.ert_threshold
        grid = self.grid if self.use_grid else None
        i = mi.UInt32(0)              # index of the segment whose front is t
        t = mi.Float(t0)              # front of the current segment
        s_f = cls.fetch(o + t * w, t)    # front sample
        fetches = mi.UInt32(1)
        active = mi.Bool(active)
        if dr.hint(self.jitter, mode="scalar"):   # first, partial segment [t0, t0 + u d]
            t_b = dr.minimum(t0 + u * d, t1)
            s_b = cls.fetch(o + t_b * w, t_b)
            if active:
                C_0, alpha_0 = cls.segment(s_f, s_b, t_b - t0)
                acc = acc.add(C_0, alpha_0, lambda: cls.segment(cls.again(s_f, o + t0 * w),
                                                               cls.again(s_b, o + t_b * w), t_b - t0))
            t, s_f, i = t_b, s_b, mi.UInt32(1)
        lam = lambda k: t0 + (mi.Float(k) + u - 1.0) * d      # no drift from t += d
        if dr.hint(grid is not None, mode="scalar"):
            ray_g = grid.ray(o, w)
            inv_d = 1.0 / d
            k_off = 1.0 - u - t0 * inv_d           # lambda_k <= t  <=>  k <= t / d + k_off
        marching = active & (lam(i + 1) <= t1) & (acc.T >= ert)
        # Software-pipelined: an iteration fetches the next sample and composites the
        # segment fetched one iteration before, so that the table lookup does not wait
        # for the fetch's memory reads.  Same segments, same order, same ERT cut.
        s_p, t_p = type(s_f)(s_f), mi.Float(t)     # front of the pending segment [s_p, s_f]
        pending = mi.Bool(False)
        while dr.hint(marching, label="preint_march"):
            t_next = lam(i + 1)
            i_next = i + 1
            skip = mi.Bool(False)
            if dr.hint(grid is not None, mode="scalar"):
                empty, t_exit = grid.cell(ray_g, t)
                # the last sample inside: the largest k with lambda_k <= t_exit (not past the
                # ray's end: a nearly parallel ray's t_exit can be ~1e30, whose k would
                # overflow the UInt32 index into a wild read)
                i_skip_f = dr.floor(dr.fma(dr.minimum(t_exit, t1), inv_d, k_off))
                skip = empty & (i_skip_f > mi.Float(i))
                i_skip = mi.UInt32(dr.maximum(i_skip_f, 0.0))
                t_next = dr.select(skip, lam(i_skip), t_next)
                i_next = dr.select(skip, i_skip, i_next)
            s_b = cls.fetch(o + t_next * w, t_next)
            if dr.hint(self.count_fetches, mode="scalar"):
                fetches += 1
            if pending:
                C_i, alpha_i = cls.segment(s_p, s_f)      # a whole segment of length d
                acc = acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_p, o + t_p * w), cls.again(s_f, o + t * w)))
            pending = ~skip               # a jump leaves no segment behind
            s_p, t_p, t, s_f, i = s_f, t, t_next, s_b, i_next
            marching &= (lam(i + 1) <= t1) & (acc.T >= ert)
        if active & pending & (acc.T >= ert):
            C_i, alpha_i = cls.segment(s_p, s_f)
            acc = acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_p, o + t_p * w), cls.again(s_f, o + t * w)))
        last = active & (t < t1) & (acc.T >= ert)             # last, partial segment [t, t1]
        if last:
            s_b = cls.fetch(o + t1 * w, t1)
            fetches += 1
            C_i, alpha_i = cls.segment(s_f, s_b, t1 - t)
            acc = acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_f, o + t * w), cls.again(s_b, o + t1 * w), t1 - t))
        if dr.hint(self.count_fetches, mode="scalar"):
            self.last_fetches = dr.select(active, fetches + (1 if self.jitter else 0), 0)
        return acc

    @staticmethod
    def dual_grid_ray(vol, o, w):
        """(x0, wn, forward, backward, 1 / wn): the ray o + t w in texel-centre coordinates
        x = p n - 1/2 (voxel centres at integers, the dual grid's faces at integer planes)."""
        nz, ny, nx = vol.scalar.shape
        x0 = dr.fma(o, mi.Vector3f(nx, ny, nz), -0.5)
        wn = w * mi.Vector3f(nx, ny, nz)
        forward, backward = wn > 0.0, wn < 0.0
        return x0, wn, forward, backward, dr.select(forward | backward, dr.rcp(wn), 0.0)

    @staticmethod
    def next_piece(dda, t, t1, d, grid, ray_g):
        """(t_next, skip): the end of the piece that starts at t -- the cell's far face (found
        afresh from the position, so nothing drifts), or an equal part of a cell longer than
        d -- or, with a macro grid, the far side of the empty cube around the piece."""
        x0, wn, forward, backward, inv_wn = dda
        x = dr.fma(wn, t, x0)
        face = dr.select(forward, dr.floor(x + FACE_EPS) + 1.0, dr.ceil(x - FACE_EPS) - 1.0)
        t_face = dr.select(forward | backward, (face - x0) * inv_wn, dr.inf)
        t_exit = dr.minimum(dr.min(t_face), t1)                    # this cell's far face
        pieces = dr.maximum(dr.ceil((t_exit - t) / d - 1e-4), 1.0)
        t_next = dr.select(pieces > 1.0, t + (t_exit - t) / pieces, t_exit)
        t_next = dr.maximum(t_next, dr.fma(dr.abs(t), 1e-6, t))    # float safety: always advance
        skip = mi.Bool(False)
        if grid is not None:
            empty, t_far = grid.cell(ray_g, 0.5 * (t + t_exit))
            skip = empty & (t_far > t)
            t_next = dr.select(skip, dr.minimum(dr.maximum(t_far, t_next), t1), t_next)
        return t_next, skip

    @dr.syntax
    def march_cells(self, cls, vol, o, w, t0, t1, active, acc):
        """Front-to-back compositing of cell-aligned segments along o + t w.

        In texel-centre coordinates x = p n - 1/2 (voxel centres at integers) the
        trilinear scalar is a cubic in t inside each cell of the dual grid and kinks at
        its faces (integer x): segments end at those crossings (a 3-D DDA, each face
        found afresh from the position, so nothing drifts) and a cell piece longer than
        d splits into equal pieces, so no segment exceeds d and none straddles a kink.
        Segments are shorter than d: the tables are rescaled to their length (exact for
        the integral-function modes).  With a macro grid, a piece whose midpoint lies in
        an empty cell jumps to the far side of the largest empty cube there (macro cells
        are bounded by dual faces, so the piece and the jump lie inside it).
        """
        d = cls.d
        ert = self.ert_threshold
        grid = self.grid if self.use_grid else None
        dda = self.dual_grid_ray(vol, o, w)
        t = mi.Float(t0)
        s_f = cls.fetch(o + t * w, t)
        fetches = mi.UInt32(1)
        ray_g = grid.ray(o, w) if grid is not None else None
        active = mi.Bool(active)
        marching = active & (t < t1) & (acc.T >= ert)
        # software-pipelined as march(): an iteration fetches the next sample and
        # composites the segment [t_p, t] fetched one iteration before
        s_p, t_p = type(s_f)(s_f), mi.Float(t)
        pending = mi.Bool(False)
        while dr.hint(marching, label="preint_march_cells"):
            t_next, skip = self.next_piece(dda, t, t1, d, grid, ray_g)
            s_b = cls.fetch(o + t_next * w, t_next)
            if dr.hint(self.count_fetches, mode="scalar"):
                fetches += 1
            if pending:
                C_i, alpha_i = cls.segment(s_p, s_f, t - t_p)
                acc = acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_p, o + t_p * w), cls.again(s_f, o + t * w),
                                                               t - t_p))
            pending = ~skip               # a jump leaves no segment behind
            s_p, t_p, s_f, t = s_f, t, s_b, t_next
            marching &= (t < t1) & (acc.T >= ert)
        if active & pending & (acc.T >= ert):
            C_i, alpha_i = cls.segment(s_p, s_f, t - t_p)
            acc = acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_p, o + t_p * w), cls.again(s_f, o + t * w),
                                                           t - t_p))
        if dr.hint(self.count_fetches, mode="scalar"):
            self.last_fetches = dr.select(active, fetches, 0)
        return acc

    @dr.syntax
    def march_cubic(self, cls, vol, o, w, t0, t1, active, acc):
        """Cell-aligned pieces as march_cells, each from the exact s(t) inside its cell.

        Inside a cell of the dual grid the trilinear scalar along the ray is a cubic in t,
        fixed by the cell's 8 voxels: one fetch of those (``eval_fetch``, the texels one
        trilinear lookup reads) at the piece's midpoint gives its coefficients
        (``piece_cubic``).  The piece is then pre-integrated as ``cubic_parts`` linear parts
        of that cubic (``Classifier.piece``: table lookups, no further fetches), so a
        segment's linear-s assumption holds to second order in the part instead of the
        piece.  Unlit only (records carry lighting from a per-sample fetch); ``pre`` reads
        the 8 voxels of its classified volume.  The tables are built for the parts,
        d = step / cubic_parts (``classifier``).
        """
        K = self.cubic_parts
        d = cls.d * K                            # the step (the tables are for its parts)
        ert = self.ert_threshold
        grid = self.grid if self.use_grid else None
        dda = self.dual_grid_ray(vol, o, w)
        x0, wn = dda[0], dda[1]
        t = mi.Float(t0)
        fetches = mi.UInt32(0)
        ray_g = grid.ray(o, w) if grid is not None else None
        active = mi.Bool(active)
        marching = active & (t < t1) & (acc.T >= ert)
        # software-pipelined: an iteration fetches the next piece and composites the
        # one fetched before (its cubic and length)
        cubic = self.piece_cubic(cls, vol, o, w, x0, wn, t, t)
        dt_p = mi.Float(0.0)
        pending = mi.Bool(False)
        while dr.hint(marching, label="preint_march_cubic"):
            t_next, skip = self.next_piece(dda, t, t1, d, grid, ray_g)
            new = self.piece_cubic(cls, vol, o, w, x0, wn, t, t_next)
            if dr.hint(self.count_fetches, mode="scalar"):
                fetches += 1
            if pending:
                C_i, alpha_i = cls.piece(cubic, dt_p, K)
                acc = acc.add(C_i, alpha_i)
            pending = ~skip               # a jump leaves no piece behind
            cubic, dt_p, t = new, t_next - t, t_next
            marching &= (t < t1) & (acc.T >= ert)
        if active & pending & (acc.T >= ert):
            C_i, alpha_i = cls.piece(cubic, dt_p, K)
            acc = acc.add(C_i, alpha_i)
        if dr.hint(self.count_fetches, mode="scalar"):
            self.last_fetches = dr.select(active, fetches, 0)
        return acc

    @staticmethod
    def piece_cubic(cls, vol, o, w, x0, wn, t_a, t_b):
        """(p_0, p_1, p_2, p_3): what a sample stores (s, or pre's (kappa, kappa c)) on the
        piece [t_a, t_b] inside one cell as the cubic sum_k p_k u^k, u in [0, 1]: the
        trilinear interpolant of the cell's 8 voxels, fetched once at the piece's midpoint
        (eval_fetch: bit 0 of a corner's index is x, bit 1 y, bit 2 z), along the line
        x = a + u e.  The interpolant is multilinear (no x^2 terms), so its Taylor
        expansion at a ends at the mixed third derivative."""
        m = 0.5 * (t_a + t_b)
        p = o + m * w
        if cls.mode == "pre":
            c = [mi.Vector4f(v[0], v[1], v[2], v[3]) for v in cls.vol_tex.eval_fetch(p)]
        else:
            c = [v[0] for v in vol.s_tex.eval_fetch(p)]
        a = dr.fma(wn, t_a, x0) - dr.floor(dr.fma(wn, m, x0))      # the piece's start in the cell
        e = wn * (t_b - t_a)                                        # and its extent
        # s = c0 + B x + C y + D z + E xy + F xz + G yz + H xyz; its derivatives at a
        B, C, D = c[1] - c[0], c[2] - c[0], c[4] - c[0]
        E, F, G = c[3] - c[2] - B, c[5] - c[4] - B, c[6] - c[4] - C
        H = c[7] - c[6] - c[5] + c[4] - c[3] + c[2] + B
        s_xy, s_xz, s_yz = E + H * a.z, F + H * a.y, G + H * a.x
        s_x = B + E * a.y + s_xz * a.z
        s_y = C + E * a.x + s_yz * a.z
        s_z = D + F * a.x + s_yz * a.y
        p0 = c[0] + s_x * a.x + (C + G * a.z) * a.y + D * a.z
        p1 = s_x * e.x + s_y * e.y + s_z * e.z
        p2 = s_xy * (e.x * e.y) + s_xz * (e.x * e.z) + s_yz * (e.y * e.z)
        p3 = H * (e.x * e.y * e.z)
        return p0, p1, p2, p3

    def aov_names(self):
        return []

    def to_string(self):
        return (f"PreintIntegrator[classification='{self.mode}', step_size={self.step_size:g}, "
                f"table_size={self.table_size or 'auto'}, ert_threshold={self.ert_threshold:g}, "
                f"empty_space_skipping={'auto' if self.skipping is None else self.skipping}, macro_cell={self.macro_cell or 'auto'}, "
                f"segments='{self.segments}', jitter={self.jitter}, shading='{self.shading}']")


mi.register_integrator("preint", lambda props: PreintIntegrator(props))
