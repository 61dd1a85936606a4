"""Empty-space skipping: a grid of macro cells, the distance to leave an empty one, and the
integrator's cache of it.

Macro cells are laid on the texel centres: along an axis with cells of ``B`` voxels,
cell c spans texel coordinates [c B, (c + 1) B] (texel i's centre at i), so the
trilinear interpolant inside it depends on texels c B .. (c + 1) B only, and s(x) there
lies in their [min, max] (the half voxel at each volume edge, where the texture clamps,
joins the edge cell).  ``B`` may differ per axis, so that cells of an anisotropic volume
are about as long in every direction.
Which cells are empty is derived per TF from the table bins its scalar range touches
(widened by a bin): a cell is empty when kappa is zero on all of them, a prefix-count
lookup per cell when the classifier changes, so the grid follows TF edits without a rebuild.  With the flags comes, per cell and per ray octant, the edge r
of the largest empty cube of cells that starts at the cell and grows the way the ray
goes: a ray leaves that cube by one of its far faces, so one jump crosses it, however
many cells it holds.
"""
import hashlib

import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import PreintError


AUTO_MAX_CELLS = 1 << 21     # bound of the automatic macro grid (8 bytes per cell)


def cell_counts(n, block):
    """Cells per axis: texel centres 0 .. n - 1 in cells of ``block`` (numpy arrays or ints)."""
    return np.maximum(1, -(-(np.asarray(n) - 1) // np.asarray(block)))


def _cell_reduce(a, B, axis, op):
    """op over texels c B .. (c + 1) B of each cell along one axis (the edge clamped): the
    whole cells by splitting that axis in a reshape (a view: no copy of the volume, in
    whatever axis order), the clamped last ones apart."""
    n = a.shape[axis]
    cells = int(cell_counts(n, B))
    full = min(cells, (n - 1) // B)                  # cells whose B + 1 texels all exist
    at = lambda sl: tuple(sl if k == axis else slice(None) for k in range(a.ndim))
    out = np.empty(a.shape[:axis] + (cells,) + a.shape[axis + 1:], a.dtype)
    if full:
        split = a[at(slice(0, full * B))].reshape(a.shape[:axis] + (full, B) + a.shape[axis + 1:])
        dst = out[at(slice(0, full))]
        op.reduce(split, axis=axis + 1, out=dst)
        op(dst, a[at(slice(B, full * B + 1, B))], out=dst)
    for c in range(full, cells):
        out[at(slice(c, c + 1))] = op.reduce(a[at(slice(c * B, min((c + 1) * B + 1, n)))], axis=axis,
                                             keepdims=True)
    return out


def _blocks(block):
    """(bx, by, bz) from one edge or three."""
    b = (block,) * 3 if np.isscalar(block) else tuple(block)
    return tuple(int(v) for v in b)


def minmax_grid(data, block):
    """(min, max) arrays of shape (cz, cy, cx) over the texels each cell's interpolant
    reads; ``block`` is the cell edge in voxels, one for all axes or (bx, by, bz)."""
    bx, by, bz = _blocks(block)
    lo, hi = data, data
    for axis, b in ((0, bz), (1, by), (2, bx)):      # z first: it shrinks the volume at no copy
        lo, hi = _cell_reduce(lo, b, axis, np.minimum), _cell_reduce(hi, b, axis, np.maximum)
    return np.ascontiguousarray(lo), np.ascontiguousarray(hi)


def cell_of(p, shape, block):
    """Cell index (x, y, z) of unit-cube points p (numpy, (..., 3)); shape is (nz, ny, nx)."""
    n, b = np.array(shape[::-1]), np.array(_blocks(block))
    return np.clip(np.floor((p * n - 0.5) / b), 0, cell_counts(n, b) - 1).astype(int)


def blocks_for(voxel_edges, edge, shape, max_cells=AUTO_MAX_CELLS):
    """Cell edge in voxels per axis for cells about ``edge`` smallest-voxel edges long
    (None: the smallest of 2, 4, 8, ... giving at most ``max_cells`` cells)."""
    lengths = np.asarray(voxel_edges) / min(voxel_edges)       # voxel edges in smallest ones
    n = np.array(shape[::-1])

    def blocks(e):    # never longer than the volume: one cell then holds it all
        return tuple(int(min(max(1, round(e / l)), max(int(k) - 1, 1))) for l, k in zip(lengths, n))

    if edge is not None:
        return blocks(edge)
    e = 2
    while np.prod(cell_counts(n, blocks(e))) > max_cells and e < max(n):
        e *= 2
    return blocks(e)


def forward_cubes(empty, max_edge):
    """Edge r of the largest all-empty cube [c, c + r)^3 per cell, over the last three axes
    (leading axes: independent grids, e.g. one per ray octant).  Cells past the grid count
    as empty: no ray integrates there.  The cube of edge k + 1 at c is the union of the
    cubes of edge k at c + {0, 1}^3, so each round is three shifted in-place ANDs."""
    r = empty.astype(np.uint8)
    cube = empty.copy()
    nd = cube.ndim
    alive = int(np.count_nonzero(cube))
    for edge in range(2, max_edge + 1):
        for axis in range(nd - 3, nd):
            dst, src = [slice(None)] * nd, [slice(None)] * nd
            dst[axis], src[axis] = slice(None, -1), slice(1, None)
            cube[tuple(dst)] &= cube[tuple(src)]
        now = int(np.count_nonzero(cube))
        if now == alive:          # a fixed point (cubes only shrink): only cubes reaching
            r += cube * np.uint8(max_edge - edge + 1)   # past the grid are left, up to the cap
            break
        alive = now
        r += cube
    return r


class MacroGrid:
    OCTANTS = 8
    MAX_EDGE = 16        # cube edge cap in cells: a TF edit costs 3 array ops per unit (CT head:
                         # frames the same as with 64, measured; edits 3x cheaper)
    MAX_CELLS = 1 << 23  # 2 idx + 1 stays an exact float index (and 64 MiB of edges)

    def __init__(self, data, block=4, scale=1.0, full=None, origin=(0, 0, 0)):
        """``data``: the stored texels (texture.Field.texels), s = scale * texel; ``full``
        (nz, ny, nx), ``origin`` (x, y, z): a brick's place in the whole volume's texels."""
        self.shape = data.shape                                      # (nz, ny, nx)
        self.full = tuple(full) if full is not None else self.shape
        self.origin = tuple(origin)
        self.block = _blocks(block)                                  # (bx, by, bz)
        cells = cell_counts(data.shape[::-1], self.block)
        if np.prod(cells) > self.MAX_CELLS:
            raise PreintError(f"macro_cell: cells of {self.block} voxels make a grid of "
                              f"{' x '.join(map(str, cells))} cells, over {self.MAX_CELLS}; "
                              f"use a larger macro_cell (or leave it out: automatic)")
        self.lo, self.hi = minmax_grid(data, self.block)
        if data.dtype != np.float32:                                 # texels of the bytes layout
            self.lo, self.hi = (np.float32(scale) * v.astype(np.float32) for v in (self.lo, self.hi))
        self.cells = [int(n) for n in self.lo.shape[::-1]]           # (cx, cy, cz)
        self.edges = None
        self._empty_key = None                                       # which cells edges is for
        self.empty_fraction = 0.0                                    # of the cells, for the TF
        self._derived = set()                                        # octants derived for it
        self._edges = None
        self._bins = None                                            # (N, j_lo, j_hi) per cell

    def bin_range(self, n):
        """Per cell, the table bins [j_lo, j_hi) of an N-entry table that its scalar range
        [lo, hi] touches, widened by one bin (so a constant cell still sees its neighbours'
        entries, as every mode's interpolated lookup does).  Cached per N."""
        if self._bins is None or self._bins[0] != n:
            u_lo = np.maximum(self.lo.astype(np.float64) * (n - 1) - 1.0, 0.0)
            u_hi = np.minimum(self.hi.astype(np.float64) * (n - 1) + 1.0, n - 1.0)
            j_lo = np.minimum(np.floor(u_lo), n - 2).astype(np.int32)
            j_hi = np.maximum(np.ceil(u_hi), j_lo + 1).astype(np.int32)
            self._bins = (n, j_lo, j_hi)
        return self._bins[1:]

    def classify(self, positive_bins, octants=range(8)):
        """Derive, for a TF, each cell's empty-cube edge for the ray octants ``octants``
        (0: occupied; an octant not derived reads 0 everywhere: no skipping, still exact).
        ``positive_bins``: per bin of the N-entry table, whether kappa > 0 on it.  The edges
        depend on the TF only through which cells are empty: a TF edit that keeps that set
        (a colour change, a scaled extinction) costs one lookup per cell, and octants the
        camera's rays do not use are derived only when a ray needs them."""
        j_lo, j_hi = self.bin_range(len(positive_bins) + 1)
        count = np.concatenate([[0], np.cumsum(positive_bins, dtype=np.int64)])
        empty = count[j_hi] == count[j_lo]
        self.empty_fraction = float(np.count_nonzero(empty)) / empty.size
        key = hashlib.blake2b(np.packbits(empty), digest_size=16).digest()
        if key != self._empty_key:
            self._empty_key, self._derived = key, set()
            self._edges = np.zeros(empty.shape + (self.OCTANTS,), np.uint8)
        todo = sorted(set(octants) - self._derived)
        if not todo:
            return
        max_edge = min(self.MAX_EDGE, max(self.cells))   # longer cubes leave the grid anyway
        # octant bit k set: the ray runs towards -x_k; flip so that it runs forward
        flips = {o: tuple(2 - k for k in range(3) if o >> k & 1) for o in todo}
        r = forward_cubes(np.stack([np.flip(empty, flips[o]) for o in todo]), max_edge)
        for i, o in enumerate(todo):
            self._edges[..., o] = np.flip(r[i], flips[o])
        self._derived |= set(todo)
        # four octants' uint8 edges per uint32 word (little-endian: octant k in byte k % 4)
        self.edges = mi.UInt32(np.ascontiguousarray(self._edges).view(np.uint32).ravel())

    def ray(self, o, w):
        """The ray o + t w in cell coordinates (texel centres of cell c at c B .. (c + 1) B),
        with what each step reuses."""
        n = mi.Vector3f(*[float(v) for v in self.full[::-1]])
        b = mi.Vector3f(*[float(v) for v in self.block])
        og = (o * n - 0.5) / b
        if any(self.origin):                                         # a brick's grid
            og -= mi.Vector3f(*[float(v) for v in self.origin]) / b
        wg = w * n / b
        back = wg < 0.0
        parallel = wg == 0.0
        inv_wg = dr.select(parallel, 0.0, dr.rcp(wg))
        t_og = dr.select(parallel, dr.inf, -og * inv_wg)      # t where cell coordinates are 0
        octant = mi.UInt32(dr.select(back.x, 1, 0) | dr.select(back.y, 2, 0) | dr.select(back.z, 4, 0))
        # the cube of edge r at cell c is left by the faces c + c_off + sgn r
        sgn, c_off = dr.select(back, -1.0, 1.0), dr.select(back, 1.0, 0.0)
        return og, wg, inv_wg, t_og, sgn, c_off, mi.Float(octant >> 2), (octant & 3) * 8

    def cell(self, ray_g, t):
        """(empty, t where the ray leaves the empty cube) at the point of parameter t.
        Index arithmetic in floats (exact below 2^24 cells): it is the loop's critical path."""
        og, wg, inv_wg, t_og, sgn, c_off, word, shift = ray_g
        c = dr.clip(dr.floor(dr.fma(wg, t, og)), 0.0, mi.Vector3f(*(n - 1 for n in self.cells)))
        idx = dr.fma(dr.fma(c.z, self.cells[1], c.y), self.cells[0], c.x)
        r = mi.Float((dr.gather(mi.UInt32, self.edges, mi.UInt32(dr.fma(idx, 2.0, word))) >> shift) & 0xFF)
        t_far = dr.fma(dr.fma(sgn, r, c + c_off), inv_wg, t_og)
        return r > 0.0, dr.min(t_far)


#: Automatic empty-space skipping: on when at least this fraction of the macro cells is
#: empty for the TF.  Measured (bench ``ess_auto``): nothing empty, skipping costs 13-15 %
#: of a frame; 72 % empty (CT head, comb TF) it gains 1.7x, 89 % (bone only) 2.6x.
AUTO_EMPTY_FRACTION = 0.25


class GridCache:
    """The macro grid of the volume last rendered, rebuilt only when the voxels or the cell
    size change, its empty cells re-derived only when the classifier or the ray octants do."""

    def __init__(self):
        self.grid = None
        self._grid_key = self._flags_key = None          # what the grid and its flags are for

    def get(self, settings, medium, classifier, classifier_key, octants=range(8)):
        """The grid to skip with in this render, or None (``settings.skipping``: on, off,
        or None for automatic: on when at least AUTO_EMPTY_FRACTION of the cells is empty)."""
        if settings.skipping is False:
            return None
        grid_key = (medium.data_key, settings.macro_cell, medium.voxel_edges)
        if self.grid is None or self._grid_key != grid_key:
            f = medium.field
            block = blocks_for(medium.voxel_edges, settings.macro_cell, f.local_shape)
            self.grid = MacroGrid(f.texels, block, f.scale, f.shape, f.origin)
            self._grid_key, self._flags_key = grid_key, None
        if self._flags_key != (classifier_key, tuple(octants)):   # re-derive the empty cells (the
            self.grid.classify(classifier.positive_bins, octants)   # grid keeps what holds)
            self._flags_key = (classifier_key, tuple(octants))
        used = bool(settings.skipping or self.grid.empty_fraction >= AUTO_EMPTY_FRACTION)
        return self.grid if used else None
