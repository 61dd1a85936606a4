"""A volume as N^3 bricks: which voxels a brick holds, and how its load is told so.

A brick owns the box [i0, i1) x [j0, j1) x [k0, k1) of the whole volume's voxels (in the
unit cube, [i0 / n, i1 / n) ...) and stores them with ``ghost`` voxels more on each side
(clipped to the volume): the trilinear lookups, the corner fetches and the gradients of
every segment it owns (front in its box; a cell piece's midpoint in its ``dual_box``) read
only those (``ghost_voxels``).

A brick's medium is made by the plugin's own constructor, from the scene's own XML with the
brick written into its tfmedium as the ``brick`` property (``frames.load_source(source,
brick)``; ``BrickSpec.to_property``): Mitsuba's loader builds plugins from properties alone,
so the spec travels as one, and a load in another thread, at the same time or in Mitsuba's
pool, sees only its own XML.  The medium reads ``spec.block`` of its file and nothing else.
Rendering and compositing are ``distributed.py``'s.
"""
import json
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

    def to_property(self):
        """The spec as the tfmedium's ``brick`` property (JSON; ``from_property`` reads it)."""
        return json.dumps({"index": self.index, "count": self.count, "lo": self.lo, "hi": self.hi,
                           "block": self.block, "shape": self.shape, "s_range": self.s_range},
                          separators=(",", ":"))

    @staticmethod
    def from_property(text):
        """The spec of a ``brick`` property (``to_property``'s JSON), checked: counts, the owned box
        and the stored block inside the volume's shape; a PreintError naming the property."""
        def bad(why):
            short = text if len(text) <= 80 else text[:77] + "..."
            return PreintError(f"brick: {why}, got {short!r} (the property is written by the brick loader, "
                               f"frames.load_source)")
        try:
            d = json.loads(text)
        except ValueError:
            raise bad("not JSON") from None
        ints = lambda v, n: isinstance(v, list) and len(v) == n and all(type(x) is int for x in v)
        keys = {"index", "count", "lo", "hi", "block", "shape", "s_range"}
        if not isinstance(d, dict) or set(d) != keys:
            raise bad(f"needs the keys {sorted(keys)}")
        shape, block, count, index = d["shape"], d["block"], d["count"], d["index"]
        # a header load's spec (distributed.header_spec) reads one voxel of a volume whose
        # shape is not known yet: no index, count 0, no shape
        if type(count) is not int or count < 0 or not (shape is None or (ints(shape, 3) and all(n >= 1 for n in shape))):
            raise bad("needs a count >= 0 and a shape of 3 positive integers (or null)")
        if not (index is None or (ints(index, 3) and all(0 <= i < count for i in index))):
            raise bad("needs an index of 3 integers in [0, count) (or null)")
        n_xyz = [None] * 3 if shape is None else shape[::-1]
        inside = lambda a, b, n: 0 <= a < b and (n is None or b <= n)
        if not (ints(d["lo"], 3) and ints(d["hi"], 3) and all(inside(a, b, n) for a, b, n in zip(d["lo"], d["hi"], n_xyz))):
            raise bad("needs lo < hi inside the volume's shape")
        if not (isinstance(block, list) and len(block) == 3 and all(ints(p, 2) for p in block)
                and all(inside(a, b, n) for (a, b), n in zip(block, n_xyz[::-1]))):
            raise bad("needs a block of 3 (start, end) pairs inside the volume's shape")
        s_range = d["s_range"]
        if s_range is not None and not (isinstance(s_range, list) and len(s_range) == 2
                                        and all(isinstance(x, (int, float)) and np.isfinite(x) for x in s_range)):
            raise bad("needs an s_range of 2 finite numbers or null")
        return BrickSpec(None if index is None else tuple(index), count, tuple(d["lo"]), tuple(d["hi"]),
                         tuple(tuple(p) for p in block), None if shape is None else tuple(shape),
                         None if s_range is None else tuple(float(x) for x in s_range))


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
