"""Fine-step quadrature of the emission-absorption integral, in plain numpy.

A deliberately separate, simple code path (no Dr.Jit, no tables, the exact TF):
the ground truth that the production modes are compared against.  Each step of
length h takes s at its midpoint and composites c (1 - e^{-kappa h}); the sum
converges to I of the design page, section 1, at second order in h.
"""
import numpy as np


def trilinear(vol, q):
    """s at unit-cube points q (..., 3) = (x, y, z): voxel centres (i + 0.5) / n, clamped."""
    nz, ny, nx = vol.shape
    out_idx, out_w = [], []
    for k, n in enumerate((nx, ny, nz)):
        u = np.clip(q[..., k] * n - 0.5, 0.0, n - 1)
        i0 = np.minimum(np.floor(u).astype(np.int64), max(n - 2, 0))
        out_idx.append((i0, np.minimum(i0 + 1, n - 1)))
        out_w.append(u - i0)
    (x0, x1), (y0, y1), (z0, z1) = out_idx
    wx, wy, wz = out_w
    v = 0.0
    for zi, fz in ((z0, 1 - wz), (z1, wz)):
        for yi, fy in ((y0, 1 - wy), (y1, wy)):
            for xi, fx in ((x0, 1 - wx), (x1, wx)):
                v = v + vol[zi, yi, xi] * (fz * fy * fx)
    return v


def box_interval(o, d):
    """Entry and exit distance of rays o + t d through [0, 1]^3 (t0 >= 0; empty: t1 <= t0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta, tb = (0.0 - o) * inv, (1.0 - o) * inv
    tmin = np.nan_to_num(np.minimum(ta, tb), nan=-np.inf)
    tmax = np.nan_to_num(np.maximum(ta, tb), nan=np.inf)
    return np.maximum(tmin.max(axis=-1), 0.0), tmax.min(axis=-1)


def fine_step(vol, tf, to_local, origins, directions, background, h, field="scalar", tf_table=None):
    """Radiance along world rays through a volume, by the midpoint rule with step h.

    ``to_local``: 4x4 matrix world -> unit cube.  ``background``: radiance behind
    (broadcast to (M, 3)).  ``field='preclassified'`` interpolates kappa and kappa c
    of the classified voxels instead of s (the model that pre-classification
    converges to); ``tf_table`` (N, 4) then classifies through that table.
    """
    A = np.asarray(to_local, dtype=np.float64)
    o = origins @ A[:3, :3].T + A[:3, 3]
    w = directions @ A[:3, :3].T
    t0, t1 = box_interval(o, w)
    M = len(o)
    C = np.zeros((M, 3))
    T = np.ones(M)
    if field == "preclassified":
        if tf_table is not None:
            grid = np.linspace(0.0, 1.0, len(tf_table))
            kappa_v = np.interp(vol, grid, tf_table[:, 0])
            kc_v = [kappa_v * np.interp(vol, grid, tf_table[:, 1 + c]) for c in range(3)]
        else:
            kappa_v, col = tf(vol)
            kc_v = [kappa_v * col[..., c] for c in range(3)]
    length = np.maximum(t1 - t0, 0.0)
    steps = int(np.ceil(length.max() / h)) if M and length.max() > 0 else 0
    for i in range(steps):
        a = t0 + i * h
        b = np.minimum(a + h, t1)
        dt = np.maximum(b - a, 0.0)
        q = o + (0.5 * (a + b))[:, None] * w
        if field == "preclassified":
            kappa = trilinear(kappa_v, q)
            kc = np.stack([trilinear(k, q) for k in kc_v], axis=-1)
            c = np.where(kappa[:, None] > 0, kc / np.maximum(kappa, 1e-30)[:, None], 0.0)
        else:
            kappa, c = tf(trilinear(vol, q))
        alpha = 1.0 - np.exp(-kappa * dt)
        C += T[:, None] * c * alpha[:, None]
        T *= 1.0 - alpha
    return C + T[:, None] * np.broadcast_to(background, (M, 3)), T
