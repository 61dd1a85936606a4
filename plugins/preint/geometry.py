"""Where a ray meets the volume: its interval in the box (cut by the crop and the clip
planes), in a brick's box, and the clip planes in the volume's unit cube.  Plain geometry
over Dr.Jit arrays: the march, the medium, the references and the bricks all use it, and it
uses none of them."""
import drjit as dr
import mitsuba as mi
import numpy as np


def unit_box_interval(o, w, box_lo=0.0, box_hi=1.0):
    """(t0, t1) of the rays o + t w through [box_lo, box_hi] (default [0, 1]^3); empty where
    t1 < t0.

    (Our own slab test: in mono variants ``BoundingBox3f.ray_intersect`` rejects
    the variant's own ``Ray3f``.)
    """
    inv = dr.rcp(w)
    ta, tb = (box_lo - o) * inv, (box_hi - o) * inv
    lo, hi = dr.minimum(ta, tb), dr.maximum(ta, tb)
    parallel, inside = w == 0.0, (o >= box_lo) & (o <= box_hi)  # avoid 0 * inf on a face
    lo = dr.select(parallel, dr.select(inside, -dr.inf, dr.inf), lo)
    hi = dr.select(parallel, dr.select(inside, dr.inf, -dr.inf), hi)
    return (dr.maximum(dr.maximum(lo.x, lo.y), lo.z),
            dr.minimum(dr.minimum(hi.x, hi.y), hi.z))


def crop_bounds(crop):
    """A crop (``read_crop``) as (lo, hi) of the kept part of the unit cube for the kernels."""
    return (0.0, 1.0) if crop is None else (mi.Vector3f(crop[0]), mi.Vector3f(crop[1]))


def local_planes(vol, planes):
    """World planes (a, b, c, d) in the volume's unit cube as (n, c): with x_w = M x + b0,
    n_w . x_w + d = (M^T n_w) . x + (n_w . b0 + d).  Opaque, so that moving a plane (an
    animation) does not compile the march again."""
    if not planes:
        return ()
    T = np.array(vol.to_world.matrix, dtype=np.float64)
    M, b0 = T[:3, :3], T[:3, 3]
    out = []
    for a, b, c, d in planes:
        n_w = np.array([a, b, c])
        n = M.T @ n_w
        out.append((dr.opaque(mi.Vector3f, [float(x) for x in n]), dr.opaque(mi.Float, float(n_w @ b0 + d))))
    return tuple(out)


def box_segment(vol, ray, active, t_max=None, clip=()):
    """(o, w, t0, t1, active, inside): world rays in the volume's unit cube and the part of
    them inside its box (up to ``t_max``), guarded so that nothing wild reaches the lookups.
    The part is cut to the medium's ``crop`` box and to the half-spaces ``clip``: (n, c)
    pairs in the unit cube, keeping n . x + c >= 0 (the integrator's clip_planes, made
    local): the region is convex, so what is left is one interval, whose ends are the cut.
    A non-finite ray (from a sensor other than the checked camera) is a miss, and a ray that
    misses the box gets [0, 0]: its t1 may be -inf, and a position o + t w with 0 * inf = NaN
    would index the grid and the tables through NaN (Dr.Jit's min/max propagate NaN, so a
    clip does not catch it): a wild read."""
    ray_l = vol.local_ray(ray)
    finite = dr.all(dr.isfinite(ray_l.o) & dr.isfinite(ray_l.d))
    o = dr.select(finite, ray_l.o, 0.0)
    w = dr.select(finite, ray_l.d, mi.Vector3f(0, 0, 1))
    active = mi.Bool(active) & finite
    t0, t1 = unit_box_interval(o, w, *crop_bounds(vol.crop))
    keep = mi.Bool(True)
    for n, c in clip:
        a, b = dr.dot(n, o) + c, dr.dot(n, w)            # n . x + c along the ray: a + t b
        cut = -a / dr.select(b != 0.0, b, 1.0)
        t0 = dr.select(b > 0.0, dr.maximum(t0, cut), t0)
        t1 = dr.select(b < 0.0, dr.minimum(t1, cut), t1)
        keep &= (b != 0.0) | (a >= 0.0)                  # parallel: all kept or all cut
    t0 = dr.maximum(t0, 0.0)
    if t_max is not None:
        t1 = dr.minimum(t1, t_max)
    inside = active & keep & (t1 > t0)
    return o, w, dr.select(inside, t0, 0.0), dr.select(inside, t1, 0.0), active, inside


def brick_window(spec, o, w, dual=False):
    """((w0, w1), hit): the interval of the rays o + t w (unit cube) in the brick's owned
    box (``dual``: its dual-grid box, for cell pieces), and whether they meet it.  Shared
    faces are computed by the same expression in both bricks, so the windows of one ray
    tile it; a ray lying in a face (parallel to it) belongs to the brick above the face
    (half-open), so to exactly one."""
    lo, hi = spec.dual_box() if dual else spec.box
    w0, w1 = mi.Float(-dr.inf), mi.Float(dr.inf)
    for k in range(3):
        inv = dr.rcp(w[k])
        ta, tb = (lo[k] - o[k]) * inv, (hi[k] - o[k]) * inv
        inside = (o[k] >= lo[k]) & ((o[k] < hi[k]) | (hi[k] >= 1.0))
        parallel = w[k] == 0.0
        w0 = dr.maximum(w0, dr.select(parallel, dr.select(inside, -dr.inf, dr.inf), dr.minimum(ta, tb)))
        w1 = dr.minimum(w1, dr.select(parallel, dr.select(inside, dr.inf, -dr.inf), dr.maximum(ta, tb)))
    hit = w1 > w0
    return (dr.select(hit, w0, 0.0), dr.select(hit, w1, 0.0)), hit
