"""The ``preint`` integrator: front-to-back ray marching through a ``tfmedium``.

The plugin reads its settings (``settings.py``), checks a render's cost, and marches each
wavefront (``march.py``) with the classifier of its mode (``classify.py``), the segments of
its kind (``segments.py``) and, when skipping, the macro grid (``macrogrid.py``); render
passes and film writing are ``render.py``'s, the derivative replay ``compositing.py``'s and
``adjoint.py``'s.
"""
from functools import partial

import drjit as dr
import mitsuba as mi
import numpy as np

from . import adjoint, blend, scattering, shading, surfaces
from .classifier_cache import ClassifierCache
from .compositing import AdjointComposite, to_spectrum
from .errors import PreintError
from .macrogrid import GridCache
from .march import Wavefront, composite, transmittance
from .render import MAX_LANES, FilmIntegrator, Seen
from .scene import background, find_tfmedium
from .geometry import box_segment, brick_window, local_planes
from .settings import CUBIC_PARTS, MIN_STEP, Settings  # noqa: F401  (MIN_STEP, CUBIC_PARTS: public)

#: Segments along the box diagonal: the march's float32 sample index stays exact, and
#: the loop bounded.
MAX_SEGMENTS = 1 << 22
#: Shadow-ray steps a camera ray may take with shadows="rays" (segments squared)
MAX_SHADOW_STEPS = float(1 << 28)
#: Segment steps a render may take, samples x segments along the diagonal: about 10 hours
#: at the ~1e9 steps a second measured on 2 cores (a render of a year was accepted)
MAX_WORK = float(1 << 45)
#: Light-transmittance grids kept (one per light, TF, data and step)
MAX_LIGHT_GRIDS = 8


#: An emitter's published values that must be finite and >= 0 (light is not negative)
EMITTER_VALUES = ("radiance.value", "irradiance.value", "intensity.value", "scale", "data")


def check_emitters(scene):
    """Refuse, naming the emitter and the value, light that is negative or not finite: it
    would render into negative pixels (from XML or after params.update()).  Every render."""
    for e in scene.emitters():
        params = mi.traverse(e)
        for key in params.keys():
            if not key.endswith(EMITTER_VALUES) or key.endswith("sampling_weight"):
                continue
            v = np.asarray(params[key], dtype=np.float64).ravel()
            if v.size and not (np.all(np.isfinite(v)) and v.min() >= 0.0):
                bad = v[~np.isfinite(v) | (v < 0)][0]
                who = e.id() or e.class_name()
                raise PreintError(f"{who}: {key} must be finite and >= 0 (light is not negative), got {bad:g}")
        for key in params.keys():            # where the light is, and which way it points
            who = e.id() or e.class_name()
            if key.endswith("to_world"):
                why = _transform_problem(params[key], "a zero or NaN direction or position")
                if why:
                    raise PreintError(f"{who}: {key} {why}")
            elif key.endswith("position"):
                v = np.asarray(params[key], dtype=np.float64).ravel()
                if not np.all(np.isfinite(v)):
                    raise PreintError(f"{who}: {key} must be finite, got {' '.join(f'{x:g}' for x in v)}")


def _transform_problem(t, nan_hint):
    """Why a transform cannot place a light or a camera, or None."""
    m = np.array(t.matrix, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)):
        return f"has NaN or infinite entries ({nan_hint})"
    scale = float(np.abs(m[:3, :3]).max())
    if not 1e-15 < scale < 1e15:
        return f"scales by {scale:.3g}, outside 1e-15..1e15 (float32 rays lose their direction)"
    return None


def check_sensor(sensor):
    """The camera's own values, named: a NaN field of view or a degenerate to_world gave
    NaN rays, blamed on look_at's up vector."""
    params = mi.traverse(sensor)
    for key in params.keys():
        if key.endswith("x_fov"):
            fov = float(np.asarray(params[key], dtype=np.float64).ravel()[0])
            if not 0.0 < fov < 180.0:
                raise PreintError(f"sensor: {key} must lie in (0, 180) degrees, got {fov:g}")
        elif key.endswith("to_world"):
            why = _transform_problem(params[key], "the camera's rays are NaN or infinite: e.g. a look_at whose up is "
                                                  "parallel to the view direction, or a NaN in it")
            if why:
                raise PreintError(f"sensor: {key} {why}")


def check_phase(phase):
    """A Henyey-Greenstein g that is not in (-1, 1) (NaN passes Mitsuba's hg) is named."""
    params = mi.traverse(phase)
    for key in params.keys():
        if key == "g" or key.endswith(".g"):
            g = float(np.asarray(params[key], dtype=np.float64).ravel()[0])
            if not -1.0 < g < 1.0:
                raise PreintError(f"phase: {phase.class_name()}'s {key} must lie in (-1, 1), got {g:g}")


class PreintIntegrator(FilmIntegrator):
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
     * - tf_eval
       - |string|
       - ``exact``: the TF integrated as the piecewise-linear function it is (``exact.py``,
         no table); ``table``: through N-entry tables (``tables.py``). (Default: ``exact``,
         or ``table`` when ``table_size`` is given)
     * - step_size
       - |float|
       - Segment length in voxel lengths (of the smallest voxel edge). (Default: 1)
     * - table_size
       - |int|
       - With ``tf_eval="table"``: entries per TF axis of every table (refused with the exact
         TF); 0 is automatic, as not given (a scene's ``-D table_size=0`` renders the
         defaults). (Default: automatic per TF: the smallest power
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
         piece), pre-integrated as ``cubic_parts`` linear parts (with the exact TF also cut
         at its extrema and control-point crossings; unlit). (Default: ``cubic`` when the
         render is unlit, ``cells`` when lit, ``even`` with ``jitter`` or the tables)
     * - cubic_parts
       - |int|
       - ``segments="cubic"``: linear parts a cell piece is pre-integrated as, 1 to 64.
         (Default: 1 with the exact TF, 8 with the tables)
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
         transmittance grid at twice the volume's resolution, the box's faces included, at
         most 128 an axis, rebuilt when the light, TF or data change) or ``rays`` (a shadow ray per sample). (Default: grid)
     * - clip_planes
       - |string|
       - "a b c d ...": 1 to 6 world-space planes; the volume exists where
         a x + b y + c z + d >= 0 for each. (Default: none)
     * - blend
       - |string|
       - ``composite`` (the emission-absorption integral), ``mip``, ``minip``, ``average``:
         the maximum, minimum or path-length mean of the trilinear scalar along the ray,
         classified once (``blend.py``; unlit, not differentiable). (Default: ``composite``)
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
    classification and segment kind, unlit, composite, and without scattering or opaque
    surfaces (``settings.REQUIREMENTS``): the derivative pass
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
    partial segment is rescaled (the README's "``preint`` properties").  The march stops at the first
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
    is_preint = True    # duck-typed by preint.check (classes are rebuilt per variant)

    def __init__(self, props):
        FilmIntegrator.__init__(self, props)
        self.settings = Settings.from_props(props)
        self.classifiers = ClassifierCache()
        self.grids = GridCache()
        self.light_grids_kept = {}       # light-transmittance grids by what they depend on

    # the settings as the integrator's attributes (read-only), for scripts and messages
    mode = property(lambda self: self.settings.mode.name)
    step_size = property(lambda self: self.settings.step_size)
    table_size = property(lambda self: self.settings.table_size)
    segments = property(lambda self: self.settings.segments.name)
    jitter = property(lambda self: self.settings.jitter)

    def classifier(self, medium, lit, octants=range(8), ad=None):
        """(classifier, macro grid or None) for this medium: the tables and the grid are
        rebuilt only when the content they depend on changed.  ``ad``: an
        ``adjoint.DiffTables``: a classifier of its leaves for a derivative pass (not kept),
        skipping off when the TF's extinction is differentiated (see adjoint.py)."""
        cls, key = self.classifiers.get(self.settings, medium, lit)
        grid = self.grids.get(self.settings, medium, cls, key, octants)
        if ad is None:
            return cls, grid
        return (self.classifiers.differentiable(self.settings, medium, ad),
                grid if "tf_extinction" not in ad.wrt else None)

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
            full = film.size()
            if int(full[0]) * int(full[1]) >= 1:       # the crop, not the film
                raise PreintError(f"film: crop_width x crop_height is {int(size[0])} x {int(size[1])} pixels; "
                                  f"each must be >= 1")
            raise PreintError(f"film: {int(size[0])} x {int(size[1])} pixels; width and height must be >= 1")
        if pixels > MAX_LANES:
            raise PreintError(f"film: {int(size[0])} x {int(size[1])} = {pixels} pixels, over {MAX_LANES} "
                              f"(2^24) that one pass renders; lower width / height")
        if spp > 1 << 20:
            raise PreintError(f"spp: {spp} samples per pixel, over {1 << 20}")
        check_sensor(sensor)
        d, o = self.corner_rays(sensor, vol)
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(o))):
            raise PreintError("sensor: the camera's rays are NaN or infinite (a degenerate to_world, e.g. "
                              "a look_at whose up is parallel to the view direction)")
        # segments per ray along the box's diagonal, in steps of the smallest voxel edge
        st = self.settings
        diag = float(dr.norm(vol.bbox.extents())) / (st.step_size * vol.voxel_size)
        if diag > MAX_SEGMENTS:
            raise PreintError(f"step_size: {st.step_size:g} voxels gives {diag:.3g} segments along the "
                              f"volume's diagonal, over {MAX_SEGMENTS}; use a larger step_size")
        work = float(pixels) * spp * diag
        if work > MAX_WORK:
            raise PreintError(f"spp: {int(size[0])} x {int(size[1])} pixels x {spp} samples x {diag:.3g} segments along "
                              f"the volume's diagonal = {work:.3g} segment steps, over {MAX_WORK:.3g} (about 10 hours "
                              f"on 2 cores); lower spp or the film, or raise step_size")
        if st.scattering.scatters and not st.shadows.grid and diag * diag > MAX_SHADOW_STEPS:
            raise PreintError(f"shadows: 'rays' marches a shadow ray at each of {diag:.3g} samples along the "
                              f"volume's diagonal, {diag * diag:.3g} steps a ray, over {MAX_SHADOW_STEPS:.3g}; "
                              f"use shadows 'grid' or a larger step_size")
        check_emitters(scene)
        if st.scattering.scatters:
            check_phase(vol.phase_function())
        if surfaces.opaque_surfaces(scene):
            return vol, spp, tuple(range(8))       # shadow rays go every way
        return vol, spp, self.ray_octants(sensor, d)

    def sample(self, mode, scene, sampler, ray, δL=None, state_in=None, active=True, **kwargs):
        """RBIntegrator's interface: (L or its tangent, valid, aovs, state).  Primal: the
        state is L itself; Backward / Forward replay the march (compositing.py) through the
        leaves of an ``adjoint.DiffTables``, then chain them to the parameters."""
        if mode == dr.ADMode.Primal:
            L, _, _, _ = self.radiance(scene, sampler, ray, active)
            return L, mi.Bool(active), [], L
        vol = find_tfmedium(scene, "preint")
        adjoint.check_integrator(self.settings, scene)
        ad = adjoint.DiffTables(vol, adjoint.wanted(vol), self.settings.classification)
        backward = mode == dr.ADMode.Backward
        acc = AdjointComposite.of(mode)(R=mi.Spectrum(state_in), δL=mi.Spectrum(δL) if backward else None)
        with ad:
            with dr.resume_grad():        # the textures over the leaves keep their AD links
                tables = self.classifier(vol, False, ad=ad)
            if not backward:
                ad.forward()
            L, _, acc, _ = self.radiance(scene, sampler, ray, active, tables=tables, acc=acc)
        if backward:
            ad.backward()
            return L, mi.Bool(active), [], None
        return acc.δL, mi.Bool(active), [], None

    # -- per ray -------------------------------------------------------------
    def phong(self, vol):
        """The volume's (ka, kd, ks, p), None when unlit: the integrator's, or -- when it is
        given none of them -- the medium's preset's (3D Slicer's presets carry them; a preset
        never switches shading on)."""
        st = self.settings
        if st.phong is None:
            return None
        if not st.phong_given and getattr(vol, "preset_shading", None):
            d = vol.preset_shading
            return d["ambient"], d["diffuse"], d["specular"], d["specular_power"]
        return st.phong

    def lighting(self, scene, vol):
        """(lit, ambient): whether the volume is shaded with the gradient -- only with
        diffuse or specular light from a delta emitter; otherwise shading is the ambient
        factor alone (the same image, scaled) -- and that factor."""
        self.warn_about_lights(scene)
        phong = self.phong(vol)
        if phong is None:
            return False, 1.0
        ka, kd, ks, _ = phong
        lit = (kd > 0 or ks > 0) and bool(shading.delta_emitters(scene))
        return lit, (1.0 if lit else ka)

    def warn_about_lights(self, scene):
        """Say so (once per scene) when lighting is asked for and no delta emitter gives it,
        or when an area light is in a scene whose volume is lit: only delta emitters light
        the volume (area lights light opaque surfaces, and show behind the volume)."""
        st = self.settings
        what = [name for name, on in (("shading 'phong'", st.phong is not None), ("iso_values", st.iso is not None),
                                      ("scattering 'single'", st.scattering.scatters)) if on]
        if not what:
            return
        kinds = sorted({e.class_name() for e in scene.emitters()})
        if not shading.delta_emitters(scene):
            scattering.warn_once(("unlit", id(scene)), f"{what[0]}: the volume is lit by the scene's delta emitters "
                                 f"(directional, point, spot) and the scene has none (it has: "
                                 f"{', '.join(kinds) or 'no emitter'}): only the ambient term shades it")
        if any(e.get_shape() is not None for e in scene.emitters()):
            scattering.warn_once(("area", id(scene)), f"{what[0]}: an area light does not light the volume (only "
                                 f"delta emitters do); it lights opaque surfaces and shows behind the volume")

    def wavefront(self, scene, vol, cls, grid, ray, o_l, w_l, lit, ambient, clip=(), count_fetches=False):
        """The Wavefront of the camera rays ``ray``: the shader when the volume is lit, has
        isosurfaces or scatters (isosurfaces are shaded whether or not the volume is), the
        in-scattered light with its shadows."""
        st = self.settings
        wf = Wavefront(segments=st.segments, ert=st.ert_threshold, jitter=st.jitter, grid=grid,
                       cubic_parts=st.cubic_parts, emission=st.emission, count_fetches=count_fetches, clip=clip)
        scatter = cls.scatter is not None
        if not (lit or st.iso or scatter):
            return wf
        wf = wf.replace(shader=shading.Shader(scene, vol, self.phong(vol) or st.surface_phong, ray), volume_lit=lit,
                     ambient=1.0 if lit else ambient, ray_local=(o_l, w_l))
        if not scatter:
            return wf
        shadow = partial(transmittance, cls, wf.shadow(), vol)
        return wf.replace(in_scatter=scattering.InScatter(scene, vol, ray, shadow,
                                                           self.light_grids(scene, vol, cls, shadow)))

    def radiance(self, scene, sampler, ray, active, octants=range(8), u=None, tables=None, acc=None, T_in=None,
                 count_fetches=False):
        """(L, T, acc, seen): radiance along the rays, the volume's transmittance along them,
        the compositor, and what the march saw (``render.Seen``: skipping, the fetches per
        ray when ``count_fetches``); ``octants``: the ray octants that can occur (empty-space skipping
        derives those); ``u``: the jitter offsets, drawn from the sampler when not given.
        A derivative pass gives its (classifier, grid) ``tables`` and compositor ``acc``.
        A brick's medium (``distributed.py``): L is the volume's own light along the part
        of the rays the brick owns (no background: the client composites it), ``T_in`` the
        transmittance in front of it, which L and T then include (the running compositor's)."""
        vol = find_tfmedium(scene, "preint")
        lit, ambient = self.lighting(scene, vol)
        cls, grid = tables or self.classifier(vol, lit, octants)
        opaque = surfaces.opaque_surfaces(scene)
        t_s = None
        if opaque:                    # the march stops at the first opaque surface
            finite = dr.all(dr.isfinite(ray.o) & dr.isfinite(ray.d))
            si, hit, t_s = surfaces.first_surface(scene, ray, mi.Bool(active) & finite)
        clip = local_planes(vol, self.settings.clip_planes)
        o_l, w_l, t0, t1, active, inside = box_segment(vol, ray, active, t_s, clip)
        blend_mode = self.settings.blend
        if not blend_mode.composites:     # a statistic of s: nothing skipped (blend.py)
            grid, acc = None, blend_mode()
        wf = self.wavefront(scene, vol, cls, grid, ray, o_l, w_l, lit, ambient, clip, count_fetches)
        if wf.shader is not None:     # the volume's own factor went into the records
            ambient = 1.0
        if u is None:
            u = sampler.next_1d(active) if self.settings.jitter else mi.Float(1.0)
        window = None
        if vol.brick is not None:     # the segments that lie in the brick's box (SegmentRay.window)
            window, hit = brick_window(vol.brick, o_l, w_l, self.settings.segments.dual)
            inside &= hit
        acc, fetches = composite(cls, wf, o_l, w_l, t0, t1, inside, u, acc, window, T_in)
        seen = Seen(grid is not None, fetches if count_fetches else None)
        if not blend_mode.composites:
            # the classifier's control points when it has them (the exact TF, the default):
            # not uploaded again per render and per progress chunk
            C, alpha = blend.classify(acc, cls.tf_eval.control_points(vol.tf), vol.voxel_size)
            T = 1.0 - alpha
        else:
            C, T = acc.C, acc.T
        if vol.brick is not None:
            L = mi.Spectrum(0.0)
        elif opaque:
            shadow = partial(transmittance, cls, wf.shadow(), vol)
            L_s = surfaces.direct_light(scene, si, hit, sampler.next_2d(active), shadow)
            L = T * dr.select(hit, L_s, si.emitter(scene).eval(si, active & ~hit))
        else:
            L = T * background(scene, ray, active)
        if self.settings.emission or wf.in_scatter is not None:   # (lit segments leave the emission out if off)
            L += to_spectrum(C * ambient if ambient != 1.0 else C)
        return L, T, acc, seen

    def light_grids(self, scene, vol, cls, shadow):
        """Per delta light its transmittance grid (shadows="grid"), rebuilt only when the
        light, the TF, the data or the step changed; None for shadow rays per sample."""
        if not self.settings.shadows.grid:
            return None
        grids, kept = [], self.light_grids_kept
        for emitter in shading.delta_emitters(scene):
            key = (scattering.light_key(emitter), vol.tf.key, vol.data_key, cls.d, self.settings.segments,
                   vol.crop, self.settings.clip_planes)
            if key not in kept:
                if len(kept) >= MAX_LIGHT_GRIDS:
                    kept.clear()
                kept[key] = scattering.transmittance_grid(scene, vol, emitter, shadow)
            grids.append(kept[key])
        return grids

    def to_string(self):
        st = self.settings
        return (f"PreintIntegrator[classification='{st.mode.name}', step_size={st.step_size:g}, "
                f"table_size={st.table_size or 'auto'}, ert_threshold={st.ert_threshold:g}, "
                f"empty_space_skipping={'auto' if st.skipping is None else st.skipping}, "
                f"macro_cell={st.macro_cell or 'auto'}, segments='{st.segments.name}', jitter={st.jitter}, "
                f"shading='{st.shading}']")


mi.register_integrator("preint", lambda props: PreintIntegrator(props))
