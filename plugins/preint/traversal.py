"""Empty-space skipping: a grid of macro cells and the distance to leave an empty one.

Each macro cell of ``B`` voxels per axis stores the min and max of the scalar over every
voxel that the trilinear interpolant inside the cell can reach (the cell's voxels
dilated by one), so s(x) anywhere in the cell lies in [min, max].  Which cells are
empty is derived per TF from the integral function, T(max) == T(min) (kappa >= 0):
one lookup per cell when the classifier changes, so the grid follows TF edits without
a rebuild, and the marcher reads one flag per step.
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
    def __init__(self, data, block=8):
        lo, hi = minmax_grid(data, block)
        self.cells = [int(n) for n in lo.shape[::-1]]                    # (cx, cy, cz)
        # Cell extent in unit-cube coordinates: block voxels of size 1 / n
        nz, ny, nx = data.shape
        self.cell_size = [float(block / n) for n in (nx, ny, nz)]
        self.lo, self.hi = lo.ravel(), hi.ravel()
        self.empty = None

    def classify(self, zero_extinction):
        """Flag the empty cells for a TF: ``zero_extinction(lo, hi)`` on numpy arrays."""
        self.empty = mi.Bool(zero_extinction(self.lo, self.hi))

    def ray(self, o, w):
        """The ray o + t w in cell coordinates, with what each DDA step reuses."""
        inv_size = mi.Vector3f(*(1.0 / s for s in self.cell_size))
        og, wg = o * inv_size, w * inv_size
        parallel = wg == 0.0
        inv_wg = dr.rcp(dr.select(parallel, 1.0, wg))
        ahead = dr.select(wg > 0.0, 1.0, 0.0)      # the boundary the ray leaves a cell by
        return og, wg, inv_wg, ahead, parallel

    def cell(self, ray_g, t):
        """(empty flag, t where the ray leaves it) of the macro cell holding the point at t."""
        og, wg, inv_wg, ahead, parallel = ray_g
        c = dr.clip(dr.floor(og + t * wg), 0.0, mi.Vector3f(*(n - 1 for n in self.cells)))
        ci = mi.Vector3u(c)
        idx = (ci.z * self.cells[1] + ci.y) * self.cells[0] + ci.x
        t_far = dr.select(parallel, dr.inf, (c + ahead - og) * inv_wg)
        return dr.gather(mi.Bool, self.empty, idx), dr.minimum(dr.minimum(t_far.x, t_far.y), t_far.z)
