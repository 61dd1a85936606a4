"""A frame of a volume cut into bricks (``bricks.py``): each brick's part of every ray
marched where its voxels are -- a Dask worker, or this process one brick after another --
and the parts composited front to back per sample, here.

Sort-last compositing, as ParaView's IceT does it, but per camera sample: a brick marches,
for every sample of the frame, the segments whose front lies in its box
(``SegmentRay.window``: the global segments, none split), its compositor starting from
T_in, the transmittance at its front; it returns the running (C'_b, T'_b) -- premultiplied
colour and transmittance after it, T_in included.  "Over" is associative, so whatever T_in
was, the brick's own part is C_b = C'_b / T_in, T_b = T'_b / T_in, and the client
composites C = sum_b T_before(b) C_b, T = prod_b T_b in the order of the rays' entries
into the boxes.  Then L = C + T L_bg, splatted by the film as in one process.  The samples
go in chunks (CHUNK_LANES), each through all the waves: the client holds the frame's rays
and L (~180 bytes a sample) and one chunk's parts of one wave, not every brick's part of
every sample (``client_gib``, checked before the work).

Early termination crosses bricks: bricks go in waves of their distance (in bricks) from the
camera; a brick's T_in on a ray is T'_f of the nearest brick f already done in front of it
on that ray.  For a pinhole or orthographic camera every brick in front is in an earlier
wave, so T_in is the running transmittance itself -- the very float one process's march
holds there -- T_before(b) / T_in is exactly 1, and termination cuts where one process's
does, to the segment.  (Were one missing -- a camera whose rays do not start at one
point, a thin lens -- T_in would only be too large: the composite is still right, but the
brick marches further than one process's rays, which differ from it by what termination
leaves out, about ert_threshold times the radiance behind.)  A brick on which the TF's
extinction is zero over its range of s (T_b = 1 exactly, C_b = 0), or behind opaque ones
for every sample, is never rendered.

Supported: every classification and segment kind, Phong shading and isosurfaces (their
lookups stay within a segment: the ghost voxels hold them), crop, clip planes, gradient
opacity, jitter, any sampler and film.  Refused in one line: single scattering (a shadow
ray crosses bricks), opaque surfaces (their shadow rays too), blend modes.
"""
import resource
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from . import bricks
from .errors import PreintError
from .frames import FrameParams, load_source
from .settings import require
from .geometry import box_segment, brick_window, local_planes
from .volume import default_budget_gib, warn_clipped

#: Resident memory of a worker process with Mitsuba, Dr.Jit and Dask loaded, before any
#: brick (measured here: ~0.45 GiB), with a margin
BASE_GIB = 0.6
#: Bytes a stored voxel costs while its brick loads and renders beyond its texels (the
#: slabs read, the macro grid), and those of pre's classified volume or the lighting's
#: gradient texture when they are built
MARGIN_BYTES, DERIVED_BYTES = 2, 16


def check_supported(scene):
    """Refuse, before any work, what bricks cannot render."""
    from . import surfaces
    integ = scene.integrator()
    st = getattr(integ, "settings", None)
    if st is None:
        raise PreintError(f"bricks: renders with the preint integrator, not {integ.class_name()}")
    require("bricks", st)
    if surfaces.opaque_surfaces(scene):
        raise PreintError("bricks: opaque surfaces are not supported (their shadow rays cross bricks)")


# -- the worker's side -------------------------------------------------------------
def _load(source, spec):
    """The scene of ``source`` (kind, value, defines) with its tfmedium holding ``spec``."""
    return load_source(source, spec)


class _Kept:
    """A process's loaded brick scenes of the current plan (a plan's frames reuse them; a
    new plan -- another render, a scene file edited since -- drops them), the least
    recently used dropped past a budget."""

    def __init__(self):
        self.scenes = {}

    def get(self, plan_id, source, spec, keep_gib):
        key = (plan_id, spec)
        self.scenes = {k: v for k, v in self.scenes.items() if k[0] == plan_id}
        if key in self.scenes:
            self.scenes[key] = self.scenes.pop(key)          # most recent last
            return self.scenes[key][0]
        need = spec.voxels * 4 / 2**30                       # at most (float32 texels)
        while self.scenes and sum(v[1] for v in self.scenes.values()) + need > keep_gib:
            self.scenes.pop(next(iter(self.scenes)))
        scene = _load(source, spec)
        vol = scene_medium(scene)
        self.scenes[key] = (scene, vol.field.nbytes / 2**30)
        return scene


KEPT = _Kept()


def scene_medium(scene):
    from .scene import find_tfmedium
    return find_tfmedium(scene, "preint")


def apply_change(scene, change):
    """A frame's camera or TF (``frames.FrameParams``)."""
    if change:
        FrameParams(scene).apply(change)


def march_brick(scene, spp, seed, T_in=None, lanes=None):
    """(C' (n, channels), T' (n,)): the running colour and transmittance after the brick's part
    of every sample's ray, begun from ``T_in`` (1 where None): the samples of
    ``FilmIntegrator.render``'s one pass (same sampler, seed, order); ``lanes`` (a, b): those
    samples only (a lane's march is the same bits whatever others run beside it)."""
    integ, sensor = scene.integrator(), scene.sensors()[0]
    with dr.suspend_grad():
        _, spp, octants = integ.check_render(scene, sensor, spp)
        sampler, spp = integ.prepare(sensor=sensor, seed=seed, spp=spp, aovs=[])
        ray, _, _ = integ.sample_rays(scene, sensor, sampler)
        u = sampler.next_1d() if integ.settings.jitter else None
        if lanes is not None:
            dr.eval(ray, u)
            idx = lane_range(*lanes)
            ray = dr.gather(type(ray), ray, idx)
            u = None if u is None else dr.gather(mi.Float, u, idx)
        L, T, _, _ = integ.radiance(scene, sampler, ray, mi.Bool(True), octants, u,
                                 T_in=None if T_in is None else mi.Float(T_in))
        dr.eval(L, T)
    C = np.array(L, dtype=np.float32).reshape(-1, dr.width(T)).T
    return C, np.array(T, dtype=np.float32)


def lane_range(a, b):
    """UInt32 a..b-1 with ``a`` opaque: the kernels of every chunk are one (a literal offset
    compiled each chunk's anew)."""
    return dr.arange(mi.UInt32, int(b) - int(a)) + dr.opaque(mi.UInt32, int(a))


def brick_task(plan_id, source, variant, spec, change, spp, seed, T_in, keep_gib, lanes=None):
    """A Dask task: brick ``spec``'s part of a frame's samples ``lanes`` (all: None; its
    scene loaded once a process and plan)."""
    if not isinstance(spec, bricks.BrickSpec):
        spec = bricks.BrickSpec(*spec)
    t = time.perf_counter()
    scene = KEPT.get(plan_id, source, spec, keep_gib)
    apply_change(scene, change)
    C, T = march_brick(scene, spp, seed, T_in, lanes)
    return {"C": C, "T": T, "seconds": time.perf_counter() - t, "peak_gib": peak_gib()}


def range_task(variant, reader, block, owned=None):
    return bricks.brick_range(reader, block, owned)


def peak_gib():
    """This process's peak resident memory so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


# -- the client's side -------------------------------------------------------------
#: The range of s a header load maps a preset onto before the bricks' ranges are known: one
#: voxel has none (an empty range, which a preset refuses); the plan loads the header again
#: with the whole volume's range once it has it, and renders with that one
PLACEHOLDER_RANGE = (0.0, 1.0)


def header_spec(s_range=None):
    """A load that reads one voxel: the volume's shape, box and TF, for the client (its TF
    mapped onto ``s_range``, the whole volume's, when known)."""
    return bricks.BrickSpec(None, 0, (0, 0, 0), (1, 1, 1), ((0, 1), (0, 1), (0, 1)), None,
                            PLACEHOLDER_RANGE if s_range is None else s_range)


def brick_need_gib(vol, spec, derived=0):
    """Memory (GiB) a worker needs to hold and render brick ``spec`` of medium ``vol``
    (``derived``: bytes a voxel of a structure built from it)."""
    f = vol.field
    per_voxel = f.nbytes / int(np.prod(f.local_shape)) + MARGIN_BYTES + derived
    return BASE_GIB + spec.voxels * per_voxel / 2**30


def kappa_zero(tf, lo, hi):
    """Is the TF's extinction zero for every s in [lo, hi] (piecewise linear: at the ends
    and the points between)?"""
    pts, k = np.asarray(tf.points, np.float64), np.asarray(tf.extinction, np.float64)
    vals = [np.interp(lo, pts, k), np.interp(hi, pts, k)] + list(k[(pts > lo) & (pts < hi)])
    return max(vals) <= 0.0


class Plan:
    """A bricked render's fixed part, made once for a scene (and reused by its frames):
    the bricks, their ranges of s, the whole volume's range."""

    def __init__(self, source, count, variant, run_ranges, worker_memory=None, header=None):
        """``count``: bricks an axis; ``header``: the scene already loaded with
        ``header_spec()`` (the CLI's), if any."""
        import uuid
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
            raise PreintError(f"bricks: bricks an axis must be a whole number, got {count!r}")
        self.source, self.count, self.variant = source, int(count), variant
        self.id = uuid.uuid4().hex
        scene = header if header is not None else _load(source, header_spec())
        check_supported(scene)
        vol, st = scene_medium(scene), scene.integrator().settings
        ghost = bricks.ghost_voxels(st.step_size, st.segments.dual)
        self.specs = bricks.layout(vol.shape, count, ghost)
        derived = DERIVED_BYTES if st.classification.classifies_voxels or st.phong is not None else 0
        self.need = [brick_need_gib(vol, s, derived) for s in self.specs]
        if worker_memory is not None:
            worst = int(np.argmax(self.need))
            if self.need[worst] > worker_memory:
                s = self.specs[worst]
                dims = " x ".join(str(b - a) for a, b in s.block[::-1])
                raise PreintError(f"worker_memory: {worker_memory:.3g} GiB is too small for {s.name()} ({dims} "
                                  f"voxels with its ghost), which needs about {self.need[worst]:.3g} GiB; give "
                                  f"more, or more bricks")
        #: what a worker may keep of loaded bricks for the next frames: its memory less what
        #: rendering the largest brick needs
        self.keep_gib = max(0.0, (worker_memory or 4.0) - max(self.need))
        found = run_ranges([(variant, vol.reader, s.block, bricks.owned_block(s)) for s in self.specs])
        self.ranges = [r[:2] for r in found]
        self.s_range = (min(r[0] for r in self.ranges), max(r[1] for r in self.ranges))
        # the clipping warning, once for the volume (the bricks' loads do not give it)
        warn_clipped(sum(r[2] for r in found), min(r[3] for r in found), max(r[4] for r in found), vol.reader[0])
        self.specs = [bricks.with_range(s, self.s_range) for s in self.specs]
        self.scene = _load(source, header_spec(self.s_range))        # the TF on the whole range


def _eye_index(sensor, o, w, specs, dual):
    """The camera's brick index (x, y, z), clamped into the grid: the waves' origin, from
    the rays' local origins o and directions w (3, n); the bricks' boxes as the march owns
    them (``dual``: the dual-grid boxes, half a voxel lower), so that along every ray from
    the eye the bricks' distances from it grow."""
    count = specs[-1].count
    if sensor.class_name() == "OrthographicCamera":          # parallel rays: where they come from
        return tuple(0 if v > 0 else count - 1 for v in w.mean(axis=1))
    eye = []
    for k in range(3):
        step = (1, count, count * count)[k]                  # bricks are listed x fastest
        cuts = [(s.dual_box() if dual else s.box)[0][k] for s in specs[step:count * step:step]]
        eye.append(int(np.searchsorted(np.asarray(cuts, np.float32), np.float32(o[k, 0]), side="right")))
    return tuple(eye)


#: Samples a bricked frame composites at once: the client holds each brick's part of a
#: chunk only, whatever the film, spp and bricks
CHUNK_LANES = 1 << 21
#: The client's bytes a sample of the frame (its rays, weights, film positions, the
#: composited L and T: measured ~170 at 4096^2) and a sample of a chunk and brick of a wave
#: (the brick's C', T', T_in, window, hit; the running C, T)
FRAME_BYTES, CHUNK_BYTES, PART_BYTES = 180, 64, 48


def client_gib(n_lanes, wave):
    """What a bricked frame of ``n_lanes`` samples needs in the client (GiB), ``wave`` the
    most bricks in one wave."""
    chunk = min(n_lanes, CHUNK_LANES)
    return (n_lanes * FRAME_BYTES + chunk * (CHUNK_BYTES + PART_BYTES * wave)) / 2**30


def render(plan, run_bricks, spp=0, seed=0, change=None, stats=None, progress=None):
    """The frame's image (as ``mi.render``): ``run_bricks(tasks)`` runs brick_task's
    argument tuples (on Dask or here) and returns their results in order.  The samples go
    in chunks of CHUNK_LANES, each through every wave of bricks and composited at once;
    ``progress(fraction)`` is called after each wave of each chunk."""
    from .scene import background
    scene = plan.scene
    apply_change(scene, change)
    vol, integ, sensor = scene_medium(scene), scene.integrator(), scene.sensors()[0]
    st = integ.settings
    dual = st.segments.dual
    with dr.suspend_grad():
        _, spp_c, _ = integ.check_render(scene, sensor, spp)
        film = sensor.film()
        from .render import MAX_LANES
        n_lanes = int(dr.prod(film.crop_size())) * spp_c
        if n_lanes > MAX_LANES:
            raise PreintError(f"spp: a bricked frame takes one pass of at most {MAX_LANES} (2^24) samples, "
                              f"got {n_lanes}")
        # before any work (a wave holds at most count^2 bricks: a plane's worth)
        need, budget = client_gib(n_lanes, plan.count ** 2), default_budget_gib()
        if need > budget:
            raise PreintError(f"spp: a bricked frame of {n_lanes} samples needs about {need:.3g} GiB in this process, "
                              f"over its budget of {budget:.3g} GiB (half the machine's memory); lower spp or the "
                              f"film size")
        sampler, spp_c = integ.prepare(sensor=sensor, seed=seed, spp=spp_c, aovs=[])
        ray, weight, pos = integ.sample_rays(scene, sensor, sampler)
        dr.eval(ray)
        planes = local_planes(vol, st.clip_planes)

        def rays_of(a, b):
            """The samples a..b's rays in the unit cube, their box interval, background."""
            r = dr.gather(type(ray), ray, lane_range(a, b))
            o, w, t0, t1, _, inside = box_segment(vol, r, True, None, planes)
            return (o, w, inside & mi.Bool(True), t0, t1), background(scene, r, mi.Bool(True)) + dr.zeros(mi.Spectrum, b - a)
        (o0, w0, _, _, _), _ = rays_of(0, 1)
        # the waves' origin from the first ray (a pinhole's rays share its origin; an
        # orthographic camera's their direction)
        eye = _eye_index(sensor, np.array(o0).reshape(3, 1), np.array(w0).reshape(3, 1), plan.specs, dual)
    key = [sum(abs(a - b) for a, b in zip(s.index, eye)) for s in plan.specs]
    channels = dr.size_v(mi.Spectrum)
    L = np.empty((n_lanes, channels), np.float32)
    T = np.empty(n_lanes, np.float32)
    counts = {"empty": set(), "occluded": set(), "missed": set()}
    rendered = set()
    chunks, waves = -(-n_lanes // CHUNK_LANES), len(set(key))
    for c, a in enumerate(range(0, n_lanes, CHUNK_LANES)):
        b_ = min(a + CHUNK_LANES, n_lanes)
        with dr.suspend_grad():
            rays, bg = rays_of(a, b_)
            bg_c = np.array(bg, dtype=np.float64).reshape(-1, b_ - a).T
        told = None if progress is None else (lambda w, c=c: progress((c * waves + w + 1) / (chunks * waves)))
        C, T_c = _chunk(plan, run_bricks, (a, b_), key, rays, dual, vol, st.ert_threshold,
                        (change, spp, seed), (counts, rendered, stats, n_lanes, channels), told)
        L[a:b_] = C + T_c[:, None] * bg_c
        T[a:b_] = T_c
        del rays, bg, bg_c, C, T_c
    if stats is not None:
        stats.update(skipped={k: len(v - rendered) for k, v in counts.items()}, rendered=len(rendered),
                     waves={b: key[b] for b in sorted(rendered)})
    with dr.suspend_grad():
        L_dr = mi.Spectrum(*[mi.Float(L[:, c]) for c in range(L.shape[1])]) \
            if L.shape[1] > 1 else mi.Spectrum(mi.Float(L[:, 0]))
        T_dr = mi.Float(T)
        dr.eval(L_dr, T_dr)
        del L, T
        img = integ.develop(film, pos, ray, L_dr * weight, 1.0 - T_dr,
                            direct=spp_c == 1 and integ.one_pixel_a_sample(film))
    bad = int(np.count_nonzero(~np.isfinite(np.asarray(img))))
    if bad:
        raise PreintError(f"render: {bad} image value(s) are NaN or infinite")
    return img


def _chunk(plan, run_bricks, lanes, key, rays, dual, vol, ert, frame, seen, told=None):
    """(C (n, channels) float64, T (n,) float64) of the samples ``lanes``: the waves of bricks
    in order, each wave's parts composited into the running (C, T) per sample in the order
    of their windows along its ray (along every ray from the eye a brick's distance grows:
    a wave is behind the ones before it), each brick's T_in the T' of the last brick
    composited in front of it on the ray (``T_last``, its window's start ``W_last``)."""
    o, w, inside, t0, t1 = rays
    change, spp, seed = frame
    counts, rendered, stats, n_lanes, channels = seen
    n = lanes[1] - lanes[0]
    C, T = np.zeros((n, channels)), np.ones(n)
    T_last, W_last = np.ones(n, np.float32), np.full(n, -np.inf, np.float32)
    for j_wave, wave in enumerate(sorted(set(key))):
        if told is not None and j_wave:
            told(j_wave - 1)                    # (the one before is composited)
        todo = []
        for b in (b for b, k in enumerate(key) if k == wave):
            lo, hi = plan.ranges[b]
            with dr.suspend_grad():
                (w0, w1), hit = brick_window(plan.specs[b], o, w, dual)
                hit &= inside & (w1 > t0) & (w0 < t1)
            W0, HIT = np.array(w0), np.array(hit)
            if not HIT.any():
                counts["missed"].add(b)
                continue
            if kappa_zero(vol.tf, lo, hi):
                counts["empty"].add(b)
                continue
            T_in = np.where(W_last < W0, T_last, np.float32(1.0))
            if ert > 0 and np.all(T_in[HIT] < ert):
                counts["occluded"].add(b)
                continue
            todo.append((b, T_in, W0, HIT))
        results = run_bricks([(plan.id, plan.source, plan.variant, plan.specs[b], change, spp, seed,
                               None if np.all(T_in == 1.0) else T_in, plan.keep_gib,
                               None if lanes == (0, n_lanes) else lanes)
                              for b, T_in, _, _ in todo])
        if not todo:
            continue
        for (b, _, _, _), r in zip(todo, results):
            rendered.add(b)
            if stats is not None:
                stats.setdefault("bricks", []).append({"brick": list(plan.specs[b].index), "seconds": r["seconds"],
                                                       "peak_gib": r["peak_gib"], "lanes": list(lanes)})
                if "parts" in stats:            # each brick's running C' (its part of the image), for figures
                    stats["parts"] = stats["parts"] or {}
                    part = stats["parts"].setdefault(plan.specs[b].index, np.zeros((n_lanes, channels)))
                    part[lanes[0]:lanes[1]] = r["C"]
        # the wave's parts in window order per sample: bricks of one wave seldom share a ray,
        # so a sample one brick of the wave holds is composited at once, and only samples
        # several hold are sorted by their windows' starts
        shared = np.sum([HIT for _, _, _, HIT in todo], axis=0) > 1
        for k, (_, T_in, W0, HIT) in enumerate(todo):
            C, T, T_last, W_last = _over_part(C, T, T_last, W_last, HIT & ~shared, T_in, W0, results[k])
        if shared.any():
            starts = np.stack([np.where(HIT & shared, W0, np.inf) for _, _, W0, HIT in todo])
            order = np.argsort(starts, axis=0, kind="stable")
            for j in range(len(todo)):
                for k, (_, T_in, W0, HIT) in enumerate(todo):
                    sel = shared & (order[j] == k) & HIT
                    if sel.any():
                        C, T, T_last, W_last = _over_part(C, T, T_last, W_last, sel, T_in, W0, results[k])
    if told is not None:
        told(len(set(key)) - 1)
    return C, T


def _over_part(C, T, T_last, W_last, hit, T_in, W0, r):
    """A brick's part (its result ``r``: C', T' begun from T_in) composited behind (C, T) on
    the samples ``hit``.  T_in >= the true T in front (a missing brick only leaves a factor
    out): T_in = 0 means an opaque front, where the brick adds nothing."""
    if not hit.any():
        return C, T, T_last, W_last
    f = np.divide(T[hit], T_in[hit], out=np.zeros(int(hit.sum())), where=T_in[hit] > 0.0)
    C[hit] += f[:, None] * r["C"][hit].astype(np.float64)
    T[hit] = f * r["T"][hit].astype(np.float64)
    T_last[hit], W_last[hit] = r["T"][hit], W0[hit]
    return C, T, T_last, W_last


# -- runners ------------------------------------------------------------------------
def run_here(tasks):
    """Brick tasks one after another in this process (bounded memory: one brick kept)."""
    return [brick_task(*t) for t in tasks]


def ranges_here(tasks):
    return [range_task(*t) for t in tasks]


def on_dask(client):
    """(run_bricks, run_ranges) on a Dask client: a lost worker's tasks are rerun by Dask
    (they are functions of their arguments).  The tasks go through ``preint_worker.call``,
    which sets the variant before anything of ``preint`` is imported (importing it
    registers the plugins, for a variant), with the bricks as plain tuples."""
    from preint_worker import call

    def run_bricks(tasks):
        futures = [client.submit(call, t[2], f"{__name__}:brick_task", *t[:3], spec_tuple(t[3]), *t[4:],
                                 pure=False, retries=2) for t in tasks]
        return client.gather(futures)

    def run_ranges(tasks):
        return client.gather([client.submit(call, t[0], f"{__name__}:range_task", *t, pure=False, retries=2)
                              for t in tasks])
    return run_bricks, run_ranges


def runners(client=None):
    """(run_bricks, run_ranges) on the Dask ``client``, or in this process when None."""
    return on_dask(client) if client is not None else (run_here, ranges_here)


def spec_tuple(spec):
    return tuple(getattr(spec, f) for f in bricks.BrickSpec.__dataclass_fields__)


def render_bricks(source, count, variant=None, spp=0, seed=0, client=None, worker_memory=None):
    """Python's way in: the image of scene ``source`` (a scene file path, or (kind, value,
    defines) as the CLI's) rendered as count^3 bricks, on the Dask ``client``'s workers or
    in this process one brick after another."""
    variant = variant or mi.variant()
    if isinstance(source, str):
        import os
        source = ("file", os.path.abspath(source), {})
    run_bricks, run_ranges = runners(client)
    plan = Plan(source, count, variant, run_ranges, worker_memory)
    return render(plan, run_bricks, spp, seed)
