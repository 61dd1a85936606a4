"""A volume as N^3 bricks: which voxels a brick holds, and how its load is told so.

A brick owns the box [i0, i1) x [j0, j1) x [k0, k1) of the whole volume's voxels (in the
unit cube, [i0 / n, i1 / n) ...) and stores them with ``ghost`` voxels more on each side
(clipped to the volume): the trilinear lookups, the corner fetches and the gradients of
every segment it owns (front in its box; a cell piece's midpoint in its ``dual_box``) read
only those (``ghost_voxels``).

A brick's medium is made by the plugin's own constructor, from the scene's own XML, in a
load given the brick (``frames.load_source(source, brick)``: Mitsuba's loader builds
plugins from properties alone, so the spec reaches the constructor through ``loading``'s
context variable, in the loading thread only); the medium reads ``spec.block`` of its file
and nothing else.  Rendering and compositing are ``distributed.py``'s.
"""
import threading
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, replace

import numpy as np

from .errors import PreintError


@dataclass(frozen=True)
class BrickSpec:
    """One brick: ``index`` (x, y, z) of ``count`` per axis, ``lo`` / ``hi`` (x, y, z) the
    voxels it owns, ``block`` ((z0, z1), (y0, y1), (x0, x1)) the voxels it stores (ghost
    included), ``shape`` (nz, ny, nx) the whole volume's, ``s_range`` the whole volume's
    (min, max) of s (a preset is mapped onto it), or None."""
    index: tuple
    count: int
    lo: tuple
    hi: tuple
    block: tuple
    shape: tuple
    s_range: tuple = None

    @property
    def box(self):
        """(lo, hi) of the owned part of the unit cube, (x, y, z) each."""
        n = self.shape[::-1]
        return tuple(a / m for a, m in zip(self.lo, n)), tuple(b / m for b, m in zip(self.hi, n))

    def dual_box(self):
        """(lo, hi) of the dual grid's cells the brick owns for the kinds whose pieces end at
        their faces: the cells whose upper corner voxel is the brick's -- the box half a
        voxel lower, its sides at dual faces, so that no piece straddles one, and open
        (infinite) where it meets the volume's side."""
        n = self.shape[::-1]
        lo = tuple((a - 0.5) / m if a > 0 else -np.inf for a, m in zip(self.lo, n))
        hi = tuple((b - 0.5) / m if b < m else np.inf for b, m in zip(self.hi, n))
        return lo, hi

    @property
    def voxels(self):
        """Voxels stored (ghost included)."""
        return int(np.prod([b - a for a, b in self.block], dtype=np.int64))

    def name(self):
        return f"brick {self.index[0]},{self.index[1]},{self.index[2]}"


def split(n, count):
    """Cut points of n voxels into ``count`` nearly equal runs."""
    return [int(round(k * n / count)) for k in range(count + 1)]


def with_range(spec, s_range):
    """The brick with the whole volume's range of s."""
    return replace(spec, s_range=s_range)


#: The fewest voxels a brick holds an axis (its ghost is about as many on each side): a
#: brick costs ~0.4 s whatever its size, so 8^3 bricks of a 16^3 volume took minutes
MIN_BRICK_VOXELS = 4


def layout(shape, count, ghost, s_range=None):
    """The count^3 bricks of a (nz, ny, nx) volume with ``ghost`` voxels each side."""
    nz, ny, nx = (int(v) for v in shape)
    if count < 1:
        raise PreintError(f"bricks: must be >= 1 an axis, got {count}")
    if count > min(nx, ny, nz):
        raise PreintError(f"bricks: {count} bricks an axis is more than the volume's {min(nx, ny, nz)} voxels "
                          f"along its shortest axis ({nx} x {ny} x {nz})")
    if count > 1 and min(nx, ny, nz) < MIN_BRICK_VOXELS * count:
        most = max(1, min(nx, ny, nz) // MIN_BRICK_VOXELS)
        raise PreintError(f"bricks: {count} bricks an axis leave bricks of {min(nx, ny, nz) // count} voxels along "
                          f"the volume's shortest axis ({nx} x {ny} x {nz}), mostly ghost voxels, each costing "
                          f"~0.4 s to load and march: at most {most} here (bricks of >= {MIN_BRICK_VOXELS} "
                          f"voxels an axis; bricks pay off for volumes larger than one process holds)")
    cuts = [split(n, count) for n in (nx, ny, nz)]
    out = []
    for k in range(count):
        for j in range(count):
            for i in range(count):
                lo = (cuts[0][i], cuts[1][j], cuts[2][k])
                hi = (cuts[0][i + 1], cuts[1][j + 1], cuts[2][k + 1])
                block = tuple((max(0, a - ghost), min(n, b + ghost))
                              for a, b, n in zip(lo[::-1], hi[::-1], (nz, ny, nx)))
                out.append(BrickSpec((i, j, k), count, lo, hi, block, (nz, ny, nx), s_range))
    return out


def ghost_voxels(step_voxels, dual):
    """Ghost voxels a brick needs on each side: a segment owned by the brick (its front
    inside) ends up to one segment further -- ``step_voxels`` along the ray, at most that
    per axis -- and its lookups read one voxel beyond where they are (trilinear); the
    lighting's central differences one more.  Cell pieces (``dual_box``): the owned cells
    reach half a voxel below the box, the lead-in (``Segments.lead_in``) one cell more."""
    reach = 1.0 if dual else float(step_voxels)
    return int(np.ceil(reach)) + 3


#: The brick of the load in progress in this thread's context (None: the whole volume)
_SPEC = ContextVar("preint_brick", default=None)
#: One brick load at a time: a thread waiting on Mitsuba's pool runs other loads' tasks (in
#: its own context), so two brick loads at once could construct each other's medium
_LOCK = threading.Lock()


@contextmanager
def loading(spec):
    """Loads inside this block, in this thread, make their tfmedium hold brick ``spec`` only
    (``frames.load_source`` loads a brick's scene on the calling thread: Mitsuba's parallel
    loader would construct the medium where this context is not).  The spec is this
    thread's, not the process's; brick loads take turns (``_LOCK``).  Known leak: a plain load
    in another thread whose medium task this thread's load runs while it waits on the pool
    sees the spec (measured: 1 of 3 such loads); a brick named in the scene's XML is the fix."""
    with _LOCK:
        token = _SPEC.set(spec)
        try:
            yield
        finally:
            _SPEC.reset(token)


def load_spec():
    """The brick a tfmedium being constructed holds, or None (the whole volume)."""
    return _SPEC.get()


def owned_block(spec):
    """((z0, z1), (y0, y1), (x0, x1)): the voxels the brick owns, in its stored block."""
    return tuple((a - b0, b - b0) for (a, b), (b0, _) in zip(zip(spec.lo[::-1], spec.hi[::-1]), spec.block))


def brick_range(reader, block, owned=None):
    """(lo, hi, outside, v_lo, v_hi): the range of s over a brick's stored voxels, read slab
    by slab from the file (what the brick's field would hold, by the same arithmetic), for
    the whole volume's range and the empty-brick test; and over the voxels it owns
    (``owned``, within ``block``: each voxel of the volume counted once) how many map
    outside [0, 1] and their raw range, for the one clipping warning of a bricked render
    (the bricks' own loads say nothing).  ``reader``: the medium's (filename, raw, bits,
    range, storage)."""
    from . import volume
    path, raw, bits, value_range, storage = reader
    data, _ = volume.read_array(path, raw, float("inf"), need_spacing=False)
    part = volume.block_of(volume._as_3d(data, path, "filename"), block)
    a, b = volume.affine_normaliser(data.dtype, bits, value_range, source=path)
    (z0, z1), (y0, y1), (x0, x1) = owned or tuple((0, n) for n in part.shape)
    lo = hi = None
    outside, v_lo, v_hi = 0, np.inf, -np.inf
    slab = max(1, (1 << 22) // max(1, part.shape[1] * part.shape[2]))
    for z in range(0, part.shape[0], slab):
        v = np.asarray(part[z:z + slab])
        if np.issubdtype(v.dtype, np.floating) and not np.all(np.isfinite(v)):
            raise PreintError(f"filename: {path} has NaN or infinite voxel(s) in the brick of voxels {block}")
        lo, hi = (v.min(), v.max()) if lo is None else (min(lo, v.min()), max(hi, v.max()))
        mine = v[max(z0 - z, 0):max(z1 - z, 0), y0:y1, x0:x1]
        if mine.size:
            s = (mine.astype(np.float64) - a) / b
            outside += int(np.count_nonzero((s < -1e-6) | (s > 1 + 1e-6)))
            v_lo, v_hi = min(v_lo, float(mine.min())), max(v_hi, float(mine.max()))
        volume.drop_pages(part[z:z + slab])
    ends = np.array([[[lo, hi]]], dtype=data.dtype)
    packed = volume.bytes_layout(data.dtype, bits, value_range) if storage == "auto" else None
    if packed is None:
        s, _ = volume.normalise(ends, bits, value_range, source=path, warn=False)
        return float(s.min()), float(s.max()), outside, v_lo, v_hi
    _, a0, b0 = packed
    q = np.clip(ends.astype(np.int64), a0, a0 + b0) - a0
    return float(q.min()) * (1.0 / b0), float(q.max()) * (1.0 / b0), outside, v_lo, v_hi
