"""Gradient opacity: a factor on the extinction, piecewise linear in the data's gradient
magnitude (VTK's vtkVolumeProperty gradient opacity: data units per world unit).

The medium holds the nodes (``gradient_opacity``, pairs (g, o)); the segments apply the
factor as a length (``segments.gradient_opacity``): kappa scaled by a constant f on a
segment on which s is linear is the same segment f times as long, f its mean over the
segment.  Here: the nodes checked, whether they are 1 everywhere, and the factor at a point.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import PreintError

#: At most this many nodes (the lookup is unrolled in the march)
MAX_NODES = 64


def read_property(props):
    """The medium's gradient_opacity "g0 o0 g1 o1 ..." as (K, 2) pairs, checked, or None."""
    from .props import get_string, number_list
    if "gradient_opacity" not in props:
        return None
    text = get_string(props, "gradient_opacity")
    expected = "pairs 'g0 o0 g1 o1 ...'"
    v = number_list("gradient_opacity", text, expected, shown=60)
    if not v or len(v) % 2:
        raise PreintError(f"gradient_opacity: expected {expected}, got '{text[:60]}'")
    return checked_nodes(np.array(v, dtype=np.float64).reshape(-1, 2))   # before any float32 cast


def checked_nodes(tensor):
    """The (K, 2) nodes (gradient magnitude, factor): magnitudes finite and non-decreasing
    (a repeated one is a step), factors finite and >= 0, 1 to MAX_NODES of them."""
    v = np.asarray(tensor, dtype=np.float64)
    if v.ndim == 1 and v.size % 2 == 0:
        v = v.reshape(-1, 2)
    if v.ndim != 2 or v.shape[1] != 2 or not 1 <= len(v) <= MAX_NODES:
        raise PreintError(f"gradient_opacity: expected 1 to {MAX_NODES} pairs (gradient, factor), "
                          f"got shape {list(v.shape)}")
    if not np.all(np.isfinite(v)) or np.any(np.abs(v) > 1e30):
        raise PreintError("gradient_opacity: values must be finite")
    if np.any(np.diff(v[:, 0]) < 0):
        raise PreintError(f"gradient_opacity: gradient magnitudes must not decrease, got "
                          f"{' '.join(f'{x:g}' for x in v[:, 0][:8])}")
    if np.any(v[:, 1] < 0):
        raise PreintError(f"gradient_opacity: factors must be >= 0, got {v[:, 1].min():g}")
    return v


def is_one(nodes):
    """Is the factor 1 for every gradient magnitude >= 0 (then nothing is computed)?"""
    return bool(np.all(nodes[nodes[:, 0] >= 0, 1] == 1.0) and float(np.interp(0.0, nodes[:, 0], nodes[:, 1])) == 1.0)


def factor(vol, p):
    """The factor at unit-cube points p of the medium ``vol``: the trilinear interpolant's
    gradient from the 8 voxels of the cell around p (one fetch), in data units per world
    unit (x_l = L x_w: grad_w = L^T grad_l, data = vol.data_per_s s), through the nodes
    (clamped outside them)."""
    nz, ny, nx = vol.shape
    c = vol.field.eval_fetch(p)
    u = mi.Vector3f(p.x * nx, p.y * ny, p.z * nz) - 0.5
    f = u - dr.floor(u)
    lerp2 = lambda a, b, c_, d, w1, w2: dr.lerp(dr.lerp(a, b, w1), dr.lerp(c_, d, w1), w2)
    gx = lerp2(c[1] - c[0], c[3] - c[2], c[5] - c[4], c[7] - c[6], f.y, f.z) * nx
    gy = lerp2(c[2] - c[0], c[3] - c[1], c[6] - c[4], c[7] - c[5], f.x, f.z) * ny
    gz = lerp2(c[4] - c[0], c[5] - c[1], c[6] - c[2], c[7] - c[3], f.x, f.y) * nz
    L = np.array(vol.to_local.matrix, dtype=np.float64)[:3, :3]
    w = [sum(float(L[k, i]) * g for k, g in enumerate((gx, gy, gz))) for i in range(3)]
    mag = dr.sqrt(dr.fma(w[0], w[0], dr.fma(w[1], w[1], w[2] * w[2]))) * vol.data_per_s
    xs, ys = vol.go_nodes[:, 0], vol.go_nodes[:, 1]
    g = mi.Float(float(ys[0]))
    for i in range(len(xs) - 1):
        if xs[i + 1] > xs[i]:
            w_i = dr.clip((mag - float(xs[i])) / float(xs[i + 1] - xs[i]), 0.0, 1.0)
            g = dr.select(mag > float(xs[i]), dr.lerp(float(ys[i]), float(ys[i + 1]), w_i), g)
        else:                          # a step at xs[i]
            g = dr.select(mag >= float(xs[i]), float(ys[i + 1]), g)
    return g
