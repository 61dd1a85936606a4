"""Render passes and film writing: what turns per-ray radiance into images and gradients.

:class:`FilmIntegrator` is the base of the ``preint`` integrator, as Mitsuba's
``ADIntegrator`` (``mitsuba/python/ad/integrators/common.py``) is of ``prb``: the
subclass supplies ``check_render`` (what a render will spend, checked first),
``radiance`` (per ray) and ``sample`` (the primal and the derivative replays).  Mitsuba's
own ``render`` methods are not reused as they are: alpha here is the volume's opacity
1 - T (not 1 per hit), work is checked before it starts, many samples run in passes of
bounded memory, and one sample a pixel skips the splat's scatter-add.
"""
from dataclasses import dataclass
from typing import NamedTuple, Optional

import drjit as dr
import mitsuba as mi
import numpy as np

from . import adjoint
from .errors import PreintError
from .scene import find_tfmedium

#: Samples per wavefront: more are rendered in several passes (each of whole samples per
#: pixel), so that memory stays bounded whatever the film size and spp.
MAX_LANES = 1 << 24


class Seen(NamedTuple):
    """What one wavefront's march saw: whether it skipped with the macro grid, and its
    volume fetches per ray (``count_fetches``; None when not counted)."""
    skipped: bool
    fetches: Optional[object] = None


class PrimalState(NamedTuple):
    """What a derivative pass needs of the primal render before it (its ``state_in``, as
    Mitsuba's ``sample(..., state_in)`` is handed L): which render it was (scene, sensor,
    seed, spp, TF and data), its camera rays, and L per sample."""
    key: tuple
    ray: object
    L: object

    @staticmethod
    def key_of(scene, sensor, seed, spp, jitter):
        vol = find_tfmedium(scene, "preint")
        return (id(scene), id(sensor), int(seed) if jitter else None, spp, vol.tf.key, vol.data_key)

    def radiance_of(self, key, ray):
        """L when this state is of the render ``key`` and its rays are ``ray``, else None."""
        if self.key == key and dr.width(self.ray.o) == dr.width(ray.o) \
                and bool(dr.all(dr.all((self.ray.o == ray.o) & (self.ray.d == ray.d)), axis=None)):
            return self.L
        return None


@dataclass(frozen=True)
class RenderStats:
    """What a render measured (``render_measured``): samples per pixel and passes; whether
    empty space was skipped, the macro grid's empty fraction for the TF and its cell
    (voxels x, y, z; None when skipping was off); with ``count_fetches`` the volume
    fetches of each camera sample's ray (numpy, the last pass's; None otherwise); with
    ``keep_primal`` the ``PrimalState`` a derivative pass of the same render is handed
    (``render_backward(..., state_in=stats.primal)``; None otherwise)."""
    spp: int
    passes: int
    skipping: bool
    empty_fraction: Optional[float]
    macro_cell: Optional[tuple]
    fetches: Optional[np.ndarray]
    primal: Optional[PrimalState] = None


class FilmIntegrator(mi.ad.integrators.common.RBIntegrator):
    #: A render of more ray steps than this reports progress (when ``progress`` is set) in
    #: chunks of about PROGRESS_CHUNK steps: ~1e9 steps take a second here.
    PROGRESS_WORK = 1 << 32
    PROGRESS_CHUNK = 1 << 30

    def __init__(self, props):
        # CppADIntegrator's, not ADIntegrator's: that one reads max_depth / rr_depth,
        # which mean nothing here and must stay "unreferenced" when given
        mi.CppADIntegrator.__init__(self, props)
        # the PrimalState of the render mi.render's differentiable op made (``render`` with
        # evaluate=False), for the op's derivative call, which Mitsuba makes without it; taken
        # by that call, dropped by the next render
        self.op_primal = None
        # callable(fraction done), set by the CLI for long renders; an exception it raises stops
        # the render (the viewer cancels a stale frame so)
        self.progress = None
        # with ``progress``: march every render in this many lane ranges (the viewer: a frame it
        # can cancel between them); None: chunks only for renders of much work
        self.progress_chunks = None

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """ADIntegrator.render, but alpha is the volume's opacity 1 - T, work is checked
        before it starts, large sample counts run in passes, and a non-finite image raises.
        ``evaluate=False`` is how mi.render calls it (from its differentiable op, which has no
        way to hand the primal to its derivative call): with a parameter to differentiate, the
        primal state is then kept for that call (``op_primal``)."""
        img, stats = self.render_measured(scene, sensor, seed, spp, develop, keep_primal=not evaluate)
        self.op_primal = stats.primal
        return img

    def render_measured(self, scene, sensor=0, seed=0, spp=0, develop=True, count_fetches=False,
                        keep_primal=False):
        """(image, RenderStats): ``render``'s image and what the render measured; with
        ``keep_primal`` (and a parameter to differentiate, and one pass of samples) the stats
        hold the ``PrimalState`` that ``render_backward`` / ``render_forward`` take as
        ``state_in``, saving them a primal march."""
        if not develop:
            raise PreintError("develop: the preint integrator returns developed images only")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        vol, spp, octants = self.check_render(scene, sensor, spp)
        film = sensor.film()
        pixels = int(dr.prod(film.crop_size()))
        keep = keep_primal and bool(adjoint.wanted(vol)) and spp * pixels <= MAX_LANES
        if keep:                               # a derivative pass will follow: refuse it now
            adjoint.check_integrator(self.settings, scene)
        self.op_primal = primal = None
        per_pass = max(1, min(spp, MAX_LANES // pixels))
        direct = spp == 1 and self.one_pixel_a_sample(film)      # one pass, each sample its pixel
        with dr.suspend_grad():
            block = None
            done = passes = 0
            while done < spp:
                k = min(per_pass, spp - done)
                sampler, k = self.prepare(sensor=sensor, seed=mi.sample_tea_32(seed, done)[0] if done else seed,
                                          spp=k, aovs=self.aov_names())
                if block is None and not direct:
                    block = film.create_block()
                    block.set_coalesce(block.coalesce() and k >= 4)
                ray, weight, pos = self.sample_rays(scene, sensor, sampler)
                u = sampler.next_1d() if self.settings.jitter else None
                L, T, seen = self.radiance_in_chunks(scene, sampler, ray, u, octants, vol, done / spp, k / spp,
                                                     count_fetches)
                if keep:                   # a derivative pass follows: it needs L per sample
                    primal = PrimalState(PrimalState.key_of(scene, sensor, seed, spp, self.settings.jitter),
                                         mi.Ray3f(ray.o, ray.d), L)
                if direct:
                    block = self.block_of(film, L * weight, 1.0 - T)
                else:
                    mi.ad.integrators.common.ADIntegrator._splat_to_block(
                        block, film, pos, value=L * weight, weight=1.0, alpha=1.0 - T,
                        aovs=[], wavelengths=ray.wavelengths)
                done += k
                passes += 1
                if done < spp:
                    dr.eval(block.tensor())
                del sampler, ray, weight, pos, L, T, u
            fetches = None if seen.fetches is None else np.array(seen.fetches)
            film.put_block(block)
            img = film.develop()
            bad = int(np.count_nonzero(~np.isfinite(np.asarray(img))))
            if bad:
                raise PreintError(f"render: {bad} image value(s) are NaN or infinite; the radiance of an "
                                  f"emitter or surface behind the volume is the likely cause")
            grid = self.grids.grid if self.settings.skipping is not False else None
            return img, RenderStats(spp, passes, seen.skipped, None if grid is None else grid.empty_fraction,
                                    None if grid is None else tuple(grid.block), fetches, primal)

    def radiance_in_chunks(self, scene, sampler, ray, u, octants, vol, start, share, count_fetches=False):
        """(L, T, Seen) of every lane; with a ``progress`` callback (set by the CLI) and much
        work, lane ranges are marched one after another and progress reported as the
        fraction of the render done.  The rays and jitter are drawn once, before, so every
        lane's samples and its arithmetic are those of one wavefront: the image is the same
        bits."""
        n = dr.width(ray.o)
        steps = float(dr.norm(vol.bbox.extents())) / (self.settings.step_size * vol.voxel_size)
        chunks = min(64, int(np.ceil(n * steps / self.PROGRESS_CHUNK)))
        if self.progress_chunks is not None:
            chunks = min(int(self.progress_chunks), n)
        elif n * steps <= self.PROGRESS_WORK:
            chunks = 1
        if self.progress is None or chunks < 2:
            L, T, _, seen = self.radiance(scene, sampler, ray, mi.Bool(True), octants, u, count_fetches=count_fetches)
            return L, T, seen
        dr.eval(ray, u)
        L, T = dr.zeros(mi.Spectrum, n), dr.zeros(mi.Float, n)
        fetches = dr.zeros(mi.UInt32, n) if count_fetches else None
        bounds = np.linspace(0, n, chunks + 1).astype(np.int64)
        for j in range(chunks):
            idx = dr.arange(mi.UInt32, int(bounds[j]), int(bounds[j + 1]))
            L_j, T_j, _, seen = self.radiance(scene, sampler, dr.gather(type(ray), ray, idx), mi.Bool(True), octants,
                                              None if u is None else dr.gather(mi.Float, u, idx),
                                              count_fetches=count_fetches)
            dr.scatter(L, L_j, idx)
            dr.scatter(T, T_j, idx)
            if count_fetches:
                dr.scatter(fetches, seen.fetches, idx)
            dr.eval(L, T)
            self.progress(start + share * (j + 1) / chunks)
        return L, T, Seen(seen.skipped, fetches)

    def derivative_rays(self, scene, params, sensor, seed, spp):
        """What a derivative pass needs, checked before it starts, and its samples:
        (sensor, film, sampler, spp, rays, weights, film positions)."""
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        adjoint.check_parameters(params)
        vol, spp_checked, _ = self.check_render(scene, sensor, spp)
        adjoint.check_integrator(self.settings, scene)
        pixels = int(dr.prod(sensor.film().crop_size()))
        if pixels * spp_checked > MAX_LANES:
            raise PreintError(f"spp: a derivative pass renders {pixels} pixels x {spp_checked} spp in one pass, over "
                              f"{MAX_LANES} (2^24) samples; lower spp or the film size")
        adjoint.wanted(vol)                    # names a parameter that cannot be differentiated
        sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
        ray, weight, pos = self.sample_rays(scene, sensor, sampler)
        return sensor, sensor.film(), sampler, spp, ray, weight, pos

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0, state_in=None):
        """The image's tangent (RBIntegrator.render_forward, checked first); ``state_in``: the
        primal render's ``PrimalState`` (``primal_radiance``)."""
        with dr.suspend_grad():
            sensor, film, sampler, spp, ray, weight, pos = self.derivative_rays(scene, params, sensor, seed, spp)
            L = self.primal_radiance(scene, sensor, seed, spp, sampler, ray, state_in)
            δL, valid, _, _ = self.sample(dr.ADMode.Forward, scene, sampler, ray, state_in=L)
            return self.develop(film, pos, ray, δL * weight, dr.select(valid, 1.0, 0.0),
                                direct=spp == 1 and self.one_pixel_a_sample(film))

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0, state_in=None):
        """Gradients into the parameters (RBIntegrator.render_backward, checked first);
        ``state_in``: the primal render's ``PrimalState`` (``primal_radiance``)."""
        with dr.suspend_grad():
            sensor, film, sampler, spp, ray, weight, pos = self.derivative_rays(scene, params, sensor, seed, spp)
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
            L = self.primal_radiance(scene, sensor, seed, spp, sampler, ray, state_in)
            self.sample(dr.ADMode.Backward, scene, sampler, ray, δL=δL, state_in=L)
            dr.eval()

    def primal_radiance(self, scene, sensor, seed, spp, sampler, ray, state_in=None):
        """L per sample: the primal state's when it is of this render and these rays --
        ``state_in``, or else the one mi.render's op kept (``op_primal``: mi.render draws the
        derivative pass's samples with another seed; with a deterministic sampler --
        stratified, no jitter -- they are the same rays) --, else marched again (on a clone
        of the sampler: the same samples as the replay).  A ``state_in`` of another render
        is refused."""
        key = PrimalState.key_of(scene, sensor, seed, spp, self.settings.jitter)
        if state_in is not None:
            if not isinstance(state_in, PrimalState):
                raise PreintError(f"state_in: a PrimalState (RenderStats.primal of render_measured(..., "
                                  f"keep_primal=True)) or None, not {type(state_in).__name__}")
            L = state_in.radiance_of(key, ray)
            if L is None:
                raise PreintError("state_in: the primal state of another render (its scene, sensor, seed, spp, "
                                  "TF, data or rays differ from this derivative pass's)")
            return L
        kept, self.op_primal = self.op_primal, None
        L = None if kept is None else kept.radiance_of(key, ray)
        if L is not None:
            return L
        return self.sample(dr.ADMode.Primal, scene, sampler.clone(), ray)[0]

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

    def aov_names(self):
        return []
