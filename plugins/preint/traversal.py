"""Empty-space skipping: a grid of macro cells and the distance to leave an empty one.

Each macro cell of ``B`` voxels per axis stores the min and max of the scalar over every
voxel that the trilinear interpolant inside the cell can reach (the cell's voxels
dilated by one), so s(x) anywhere in the cell lies in [min, max].  Which cells are
empty is derived per TF from the integral function, T(max) == T(min) (kappa >= 0):
one lookup per cell when the classifier changes, so the grid follows TF edits without
a rebuild.  With the flags comes each cell's distance to the nearest occupied cell, so
the marcher reads one number per step and leaves a whole empty block in one jump.
"""
import drjit as dr
import mitsuba as mi
import numpy as np


def _dilate(a, op):
    """op over each voxel's 3x3x3 neighbourhood (edges clamped), separably."""
    for axis in range(3):
        p = np.pad(a, [(1, 1) if k == axis else (0, 0) for k in range(3)], mode="edge")
        sl = lambda lo, hi: tuple(slice(lo, p.shape[k] - hi) if k == axis else slice(None) for k in range(3))
        a = op(op(p[sl(0, 2)], p[sl(1, 1)]), p[sl(2, 0)])
    return a


def minmax_grid(data, block):
    """(min, max) arrays of shape (cz, cy, cx) over blocks of ``block`` voxels."""
    lo, hi = _dilate(data, np.minimum), _dilate(data, np.maximum)
    shape = [int(np.ceil(n / block)) for n in data.shape]
    pad = [(0, c * block - n) for c, n in zip(shape, data.shape)]
    lo = np.pad(lo, pad, mode="edge").reshape(shape[0], block, shape[1], block, shape[2], block)
    hi = np.pad(hi, pad, mode="edge").reshape(shape[0], block, shape[1], block, shape[2], block)
    return lo.min(axis=(1, 3, 5)), hi.max(axis=(1, 3, 5))


class MacroGrid:
    def __init__(self, data, block=4):
        lo, hi = minmax_grid(data, block)
        self.cells = [int(n) for n in lo.shape[::-1]]                    # (cx, cy, cz)
        # Cell extent in unit-cube coordinates: block voxels of size 1 / n
        nz, ny, nx = data.shape
        self.cell_size = [float(block / n) for n in (nx, ny, nz)]
        self.lo, self.hi = lo, hi
        self.radius = None

    def classify(self, zero_extinction, max_radius=64):
        """Derive, for a TF, each cell's empty radius r: the L-inf distance (in cells) to the
        nearest occupied cell (0: occupied).  Every cell of the block of (2r - 1)^3 cells
        centred on it is empty, so a ray can leave that whole block in one jump
        (proximity clouds).  ``zero_extinction(lo, hi)`` works on numpy arrays."""
        occupied = ~zero_extinction(self.lo, self.hi)
        radius = np.where(occupied, 0, max_radius).astype(np.float32)
        reach = occupied.astype(np.uint8)
        for r in range(1, max_radius):
            if reach.all():
                break
            reach = _dilate(reach, np.maximum)           # occupied within L-inf distance r
            radius[(radius == max_radius) & (reach > 0)] = r
        self.radius = mi.Float(radius.ravel())

    def ray(self, o, w):
        """The ray o + t w in cell coordinates, with what each DDA step reuses."""
        inv_size = mi.Vector3f(*(1.0 / s for s in self.cell_size))
        og, wg = o * inv_size, w * inv_size
        parallel = wg == 0.0
        inv_wg = dr.rcp(dr.select(parallel, 1.0, wg))
        ahead = dr.select(wg > 0.0, 1.0, 0.0)      # the boundary the ray leaves a cell by
        return og, wg, inv_wg, ahead, parallel

    def cell(self, ray_g, t):
        """(empty, t where the ray leaves the empty block) at the point of parameter t."""
        og, wg, inv_wg, ahead, parallel = ray_g
        c = dr.clip(dr.floor(og + t * wg), 0.0, mi.Vector3f(*(n - 1 for n in self.cells)))
        ci = mi.Vector3u(c)
        r = dr.gather(mi.Float, self.radius, (ci.z * self.cells[1] + ci.y) * self.cells[0] + ci.x)
        # the block [c - (r - 1), c + r) in cell units; leave it by the face ahead
        face = c + dr.select(ahead > 0.0, r, 1.0 - r)
        t_far = dr.select(parallel, dr.inf, (face - og) * inv_wg)
        return r > 0.0, dr.minimum(dr.minimum(t_far.x, t_far.y), t_far.z)
