"""Fine-step quadrature of the emission-absorption integral, in plain numpy.

A deliberately separate, simple code path (no Dr.Jit, no tables, the exact TF):
the ground truth that the production modes are compared against.  Each step of
length h takes s at its midpoint and composites c (1 - e^{-kappa h}); the sum
converges to the emission-absorption integral I = int kappa c T + T L_bg (Max 1995,
"Optical models for direct volume rendering") at second order in h.
"""
from collections import namedtuple

import numpy as np


def _cells(vol, q):
    """Per axis (x, y, z) of unit-cube points q: the cell's voxel indices (i0, i1), the
    fraction in it (clamped to the end voxels), and u, the position in voxel-centre units."""
    out = []
    for k, n in enumerate(vol.shape[::-1]):
        u = q[..., k] * n - 0.5
        c = np.clip(u, 0.0, n - 1)
        i0 = np.minimum(np.floor(c).astype(np.int64), max(n - 2, 0))
        out.append(((i0, np.minimum(i0 + 1, n - 1)), c - i0, u))
    return out


def trilinear(vol, q):
    """s at unit-cube points q (..., 3) = (x, y, z): voxel centres (i + 0.5) / n, clamped."""
    ((x0, x1), wx, _), ((y0, y1), wy, _), ((z0, z1), wz, _) = _cells(vol, q)
    v = 0.0
    for zi, fz in ((z0, 1 - wz), (z1, wz)):
        for yi, fy in ((y0, 1 - wy), (y1, wy)):
            for xi, fx in ((x0, 1 - wx), (x1, wx)):
                v = v + vol[zi, yi, xi] * (fz * fy * fx)
    return v


def trilinear_gradient(vol, q):
    """The gradient (..., 3) in unit-cube coordinates of the trilinear s at points q: its
    derivative inside the cell around q (numpy, from the cell's 8 voxels; clamped outside)."""
    cells = _cells(vol, q)
    (x0, x1), fx, _ = cells[0]
    (y0, y1), fy, _ = cells[1]
    (z0, z1), fz, _ = cells[2]
    # per unit-cube length: n per axis; clamped: no slope past the end voxels
    inside = [((u >= 0) & (u <= n - 1)) * float(n) for (_, _, u), n in zip(cells, vol.shape[::-1])]
    v = lambda z, y, x: vol[z, y, x]
    gx = ((1 - fy) * (1 - fz) * (v(z0, y0, x1) - v(z0, y0, x0)) + fy * (1 - fz) * (v(z0, y1, x1) - v(z0, y1, x0))
          + (1 - fy) * fz * (v(z1, y0, x1) - v(z1, y0, x0)) + fy * fz * (v(z1, y1, x1) - v(z1, y1, x0)))
    gy = ((1 - fx) * (1 - fz) * (v(z0, y1, x0) - v(z0, y0, x0)) + fx * (1 - fz) * (v(z0, y1, x1) - v(z0, y0, x1))
          + (1 - fx) * fz * (v(z1, y1, x0) - v(z1, y0, x0)) + fx * fz * (v(z1, y1, x1) - v(z1, y0, x1)))
    gz = ((1 - fx) * (1 - fy) * (v(z1, y0, x0) - v(z0, y0, x0)) + fx * (1 - fy) * (v(z1, y0, x1) - v(z0, y0, x1))
          + (1 - fx) * fy * (v(z1, y1, x0) - v(z0, y1, x0)) + fx * fy * (v(z1, y1, x1) - v(z0, y1, x1)))
    return np.stack([gx * inside[0], gy * inside[1], gz * inside[2]], axis=-1)


def voxel_gradient(vol):
    """Central differences at the voxels, one-sided at the faces: (gx, gy, gz) per voxel, in
    texel units (np.gradient's rule); the shading normal interpolates them trilinearly."""
    axes = [k for k in (2, 1, 0)]                       # x, y, z of a (z, y, x) array
    return [np.gradient(vol, axis=k) if vol.shape[k] > 1 else np.zeros_like(vol) for k in axes]


def phong(grad, q, p_world, view, to_local, coefficients, lights):
    """(L_c, L_w) of the Blinn-Phong model at unit-cube points q (world points p_world,
    view directions ``view`` towards the eye), for ``lights``: dicts {"type": "directional",
    "direction", "irradiance"} or {"type": "point", "position", "intensity"} (RGB)."""
    ka, kd, ks, power = coefficients
    nz, ny, nx = grad[0].shape
    A = np.asarray(to_local, dtype=np.float64)[:3, :3]
    g = np.stack([trilinear(gv, q) for gv in grad], axis=-1) @ (A.T @ np.diag([nx, ny, nz])).T
    norm = np.linalg.norm(g, axis=-1, keepdims=True)
    lit = norm > 1e-12
    n = np.where(lit, g / np.where(lit, norm, 1.0), 0.0)
    n = np.where((n * view).sum(-1, keepdims=True) < 0, -n, n)
    D = np.zeros(q.shape[:-1] + (3,))
    S = np.zeros_like(D)
    for light in lights:
        if light["type"] == "directional":
            l = -np.asarray(light["direction"], np.float64)
            l = np.broadcast_to(l / np.linalg.norm(l), q.shape)
            E = np.broadcast_to(np.asarray(light["irradiance"], np.float64), D.shape)
        else:
            to = np.asarray(light["position"], np.float64) - p_world
            r2 = (to ** 2).sum(-1, keepdims=True)
            l = to / np.sqrt(r2)
            E = np.asarray(light["intensity"], np.float64) / r2
        D += E * np.maximum((n * l).sum(-1, keepdims=True), 0.0)
        h = l + view
        h /= np.linalg.norm(h, axis=-1, keepdims=True)
        S += E * np.maximum((n * h).sum(-1, keepdims=True), 0.0) ** power
    return ka + kd * D * lit, ks * S * lit


def box_interval(o, d, box=None, planes=()):
    """Entry and exit distance of rays o + t d through [0, 1]^3, or the ``box`` (lo, hi) in
    it (a crop), within the half-spaces ``planes`` ((n, c): n . x + c >= 0, unit cube)
    (t0 >= 0; empty: t1 <= t0)."""
    lo, hi = (np.zeros(3), np.ones(3)) if box is None else (np.asarray(box[0]), np.asarray(box[1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta, tb = (lo - o) * inv, (hi - o) * inv
    tmin = np.nan_to_num(np.minimum(ta, tb), nan=-np.inf)
    tmax = np.nan_to_num(np.maximum(ta, tb), nan=np.inf)
    t0, t1 = np.maximum(tmin.max(axis=-1), 0.0), tmax.min(axis=-1)
    for n, c in planes:
        a, b = o @ n + c, d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            cut = -a / b
        t0 = np.where(b > 0, np.maximum(t0, cut), t0)
        t1 = np.where(b < 0, np.minimum(t1, cut), np.where((b == 0) & (a < 0), -np.inf, t1))
    return t0, t1


def scene_cut(scene, m):
    """(box, planes) of the region the scene's volume exists in: the medium ``m``'s crop and
    the integrator's clip planes, (n, c) in the unit cube (numpy; world planes a x + b y +
    c z + d >= 0 made local)."""
    T = np.array(m.to_world.matrix, dtype=np.float64)
    world = getattr(getattr(scene.integrator(), "settings", None), "clip_planes", ())
    return m.crop, [(T[:3, :3].T @ np.array(p[:3]), float(np.array(p[:3]) @ T[:3, 3] + p[3])) for p in world]


def fine_step(vol, tf, to_local, origins, directions, background, h, field="scalar", tf_table=None,
              shading=None, box=None, planes=(), gradient_opacity=None):
    """Radiance along world rays through a volume, by the midpoint rule with step h.

    ``to_local``: 4x4 matrix world -> unit cube.  ``background``: radiance behind
    (broadcast to (M, 3)).  ``field='preclassified'`` interpolates kappa and kappa c
    of the classified voxels instead of s (the model that pre-classification
    converges to); ``tf_table`` (N, 4) then classifies through that table.
    ``shading``: (coefficients, lights) of ``phong``: each step's emission c (1 - e^-tau)
    becomes (c L_c + L_w)(1 - e^-tau), the light at its midpoint.
    """
    A = np.asarray(to_local, dtype=np.float64)
    o = origins @ A[:3, :3].T + A[:3, 3]
    w = directions @ A[:3, :3].T
    t0, t1 = box_interval(o, w, box, planes)
    miss = ~(t1 > t0)                    # (their t may be infinite: keep them out of the lookups)
    t0, t1 = np.where(miss, 0.0, t0), np.where(miss, 0.0, t1)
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
    grad = voxel_gradient(vol) if shading is not None else None
    length = np.maximum(t1 - t0, 0.0)
    steps = int(np.ceil(length.max() / h)) if M and length.max() > 0 else 0
    chunk = max(1, min(steps, (1 << 21) // max(M, 1)))   # steps per vectorised block
    for i0 in range(0, steps, chunk):
        i = np.arange(i0, min(i0 + chunk, steps))
        a = t0[:, None] + i[None, :] * h                  # (M, K) step fronts
        b = np.minimum(a + h, t1[:, None])
        dt = np.maximum(b - a, 0.0)
        q = o[:, None, :] + (0.5 * (a + b))[..., None] * w[:, None, :]
        if field == "preclassified":
            kappa = trilinear(kappa_v, q)
            kc = np.stack([trilinear(k, q) for k in kc_v], axis=-1)
            c = np.where(kappa[..., None] > 0, kc / np.maximum(kappa, 1e-30)[..., None], 0.0)
        else:
            kappa, c = tf(trilinear(vol, q))
        if gradient_opacity is not None:    # (nodes, data per s): the factor at each point
            nodes, data_per_s = gradient_opacity
            mag = np.linalg.norm(trilinear_gradient(vol, q) @ A[:3, :3], axis=-1) * data_per_s
            kappa = kappa * np.interp(mag, nodes[:, 0], nodes[:, 1])
        if shading is not None:
            p_world = origins[:, None, :] + (0.5 * (a + b))[..., None] * directions[:, None, :]
            L_c, L_w = phong(grad, q, p_world, -directions[:, None, :], A, *shading)
            c = c * L_c + L_w
        tau = kappa * dt
        alpha = -np.expm1(-tau)
        T_before = T[:, None] * np.exp(-(np.cumsum(tau, axis=1) - tau))  # T at each step's front
        C += np.einsum("mk,mkc->mc", T_before * alpha, c)
        T = T * np.exp(-tau.sum(axis=1))
    return C + T[:, None] * np.broadcast_to(background, (M, 3)), T


# -- references through a Mitsuba scene's camera -------------------------------------
def camera_rays(scene):
    """World origins, directions (M, 3) of the rays through every pixel centre (row-major),
    and the film size (H, W): the rays a 1-spp, non-jittered stratified render traces."""
    import mitsuba as mi
    sensor = scene.sensors()[0]
    W, H = sensor.film().size()
    iy, ix = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    pos = mi.Point2f(((ix.ravel() + 0.5) / W).astype(np.float32),
                     ((iy.ravel() + 0.5) / H).astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    # (an orthographic camera's directions come back as one broadcast value)
    as_rows = lambda v: np.stack([np.broadcast_to(np.array(v[i], dtype=np.float64), (H * W,))
                                  for i in range(3)], axis=-1)
    return as_rows(ray.o), as_rows(ray.d), (H, W)


def constant_background(scene):
    """RGB radiance of the scene's constant environment (0 without one)."""
    import mitsuba as mi
    env = scene.environment()
    if env is None:
        return np.zeros(3)
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    v = np.array(env.eval(si), dtype=np.float64).ravel()
    return np.broadcast_to(v, (3,)).copy() if v.size in (1, 3) else v[:3]


def scene_lighting(scene):
    """(coefficients, lights) of a scene whose preint integrator shades (else None), the
    lights read from the emitters' own parameters (directional: to_world's z axis and
    irradiance; point: position and intensity) for ``phong``; spot lights are not modelled."""
    import mitsuba as mi
    from .scene import find_tfmedium
    integrator = scene.integrator()
    coefficients = integrator.phong(find_tfmedium(scene, "reference")) if hasattr(integrator, "phong") else None
    if coefficients is None:
        return None
    lights = []
    for e in scene.emitters():
        if not mi.has_flag(e.flags(), mi.EmitterFlags.Delta):
            continue
        p = mi.traverse(e)
        rgb = lambda key: np.broadcast_to(np.array(p[key], dtype=np.float64).ravel(), (3,)).copy()
        if "irradiance.value" in p:
            M = np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
            lights.append({"type": "directional", "direction": M[:3, 2] / np.linalg.norm(M[:3, 2]),
                           "irradiance": rgb("irradiance.value")})
        elif "position" in p:
            lights.append({"type": "point", "position": np.array(p["position"], dtype=np.float64).ravel(),
                           "intensity": rgb("intensity.value")})
        else:
            raise ValueError(f"scene_lighting: {e.class_name()} is not modelled by the reference")
    return coefficients, lights


FineStep = namedtuple("FineStep", "image T h_voxels change")


def fine_step_image(scene, h_voxels=None, field="scalar", tf_table=None, tol=5e-4, h_min=1 / 256, shading=None,
                    h_max=1 / 64):
    """The fine-step quadrature through the scene's camera, as an (H, W, 3) image.

    With ``h_voxels`` None the step starts at voxel/16 and halves until the image
    changes by less than ``tol`` (relative RMS) and is at most ``h_max`` voxels, or
    reaches ``h_min``.  Returns a ``FineStep``: image, transmittance, the step used (voxels) and
    the relative change of the last halving (an estimate of the remaining error).
    ``shading``: (coefficients, lights) as for ``fine_step``.
    """
    from .scene import find_tfmedium
    m = find_tfmedium(scene, "fine-step reference")
    o, d, (H, W) = camera_rays(scene)
    bg = constant_background(scene)
    to_local = np.array(m.to_local.matrix, dtype=np.float64)
    vol = m.scalar.astype(np.float64)

    box, planes = scene_cut(scene, m)

    def run(h):
        img, T = fine_step(vol, m.tf, to_local, o, d, bg, h * m.voxel_size, field, tf_table, shading,
                           box, planes, (m.go_nodes, m.data_per_s) if m.gradient_opacity_on else None)
        return img.reshape(H, W, 3), T.reshape(H, W)

    if h_voxels is not None:
        return FineStep(*run(h_voxels), h_voxels, None)
    h = 1 / 16
    prev = run(h)
    while True:
        h /= 2
        cur = run(h)
        change = np.sqrt(np.mean((cur[0] - prev[0]) ** 2)) / max(np.sqrt(np.mean(cur[0] ** 2)), 1e-12)
        if (change < tol and h <= h_max) or h <= h_min:
            return FineStep(*cur, h, change)
        prev = cur


def ray_statistic(vol, to_local, origins, directions, h, blend, box=None, planes=()):
    """Per world ray, the maximum ('mip'), minimum ('minip') or path-length mean
    ('average') of the trilinear s inside the unit cube, from samples h apart (the ends
    included; the mean by the trapezoid rule), and whether the ray met the volume."""
    A = np.asarray(to_local, dtype=np.float64)
    o = origins @ A[:3, :3].T + A[:3, 3]
    w = directions @ A[:3, :3].T
    t0, t1 = box_interval(o, w, box, planes)
    met = t1 > t0
    t0, t1 = np.where(met, t0, 0.0), np.where(met, t1, 0.0)
    h = h / np.linalg.norm(w, axis=-1)               # the world step in the ray's parameter
    n = int(np.ceil(np.max((t1 - t0) / h))) + 1 if np.any(met) else 1
    acc = {"mip": -np.inf, "minip": np.inf, "average": 0.0}[blend] * np.ones(len(o))
    extreme = {"mip": np.maximum, "minip": np.minimum}.get(blend)    # None: the path mean
    chunk = max(1, (1 << 21) // max(len(o), 1))
    for i0 in range(0, n, chunk):
        i = np.arange(i0, min(i0 + chunk, n + 1))
        t = np.minimum(t0[:, None] + i[None, :] * h[:, None], t1[:, None])
        v = trilinear(vol, o[:, None, :] + t[..., None] * w[:, None, :])
        if extreme is not None:
            acc = extreme(acc, extreme.reduce(v, axis=1))
        else:
            acc = acc + np.sum(0.5 * (v[:, 1:] + v[:, :-1]) * np.diff(t, axis=1), axis=1)
            if i0 + chunk < n + 1:     # the next block starts where this one ends
                tn = np.minimum(t0 + (i[-1] + 1) * h, t1)
                vn = trilinear(vol, o + tn[:, None] * w)
                acc = acc + 0.5 * (v[:, -1] + vn) * (tn - t[:, -1])
    if extreme is None:
        acc = acc / np.where(met, t1 - t0, 1.0)
    return np.where(met, acc, 0.0), met


def blend_image(scene, blend, h_voxels=1 / 64):
    """The image of a blend mode through the scene's camera: the fine-step statistic of s
    (``ray_statistic``) mapped through the TF, alpha = 1 - exp(-kappa(s*) voxel), over the
    scene's constant background.  (H, W, 3)."""
    from .scene import find_tfmedium
    m = find_tfmedium(scene, "blend reference")
    o, d, (H, W) = camera_rays(scene)
    box, planes = scene_cut(scene, m)
    s, met = ray_statistic(m.scalar.astype(np.float64), np.array(m.to_local.matrix, dtype=np.float64), o, d,
                           h_voxels * m.voxel_size, blend, box, planes)
    kappa, c = m.tf(s)
    alpha = np.where(met, -np.expm1(-kappa * m.voxel_size), 0.0)
    bg = np.broadcast_to(constant_background(scene), (len(o), 3))
    return (alpha[:, None] * c + (1 - alpha)[:, None] * bg).reshape(H, W, 3)


def mc_image(scene, integrator, spp, seed=0, lanes=1 << 20):
    """Mean and standard error per pixel of a Monte-Carlo integrator through the pixel
    centres (the rays of ``camera_rays``), with an independent sampler.
    Returns (mean (H, W, C) float32, as ``mi.render``'s images are, stderr (H, W, C) float64).
    (Mitsuba's bitmap writer refuses float64: ``mi.util.write_bitmap`` of a float64 array
    fails in its writer thread, leaving an empty file.)"""
    import drjit as dr
    import mitsuba as mi
    o, d, (H, W) = camera_rays(scene)
    M = len(o)
    batch = max(1, lanes // M)         # samples per launch: about ``lanes`` paths at once
    total, total_sq, n = 0.0, 0.0, 0
    b = 0
    while n < spp:
        k = min(batch, spp - n)
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed * 1000003 + b, M * k)
        ray = mi.RayDifferential3f(mi.Point3f(*[np.tile(o[:, i], k).astype(np.float32) for i in range(3)]),
                                   mi.Vector3f(*[np.tile(d[:, i], k).astype(np.float32) for i in range(3)]))
        L, _, _ = integrator.sample(scene, sampler, ray, None, True)
        L = np.array(L, dtype=np.float64)
        L = L.reshape(-1, k, M) if L.ndim == 2 else L.reshape(1, k, M)
        total = total + L.sum(axis=1)
        total_sq = total_sq + (L ** 2).sum(axis=1)
        n += k
        b += 1
        dr.eval()
    mean = total / n
    var = np.maximum(total_sq / n - mean ** 2, 0.0) * n / max(n - 1, 1)
    to_img = lambda a: np.moveaxis(a, 0, -1).reshape(H, W, -1)
    return to_img(mean).astype(np.float32), to_img(np.sqrt(var / n))


def volpath_image(scene, spp, seed=0):
    """Mitsuba's own volpath on the same scene: T L_bg for a tfmedium (a pure absorber)."""
    import mitsuba as mi
    return mc_image(scene, mi.load_dict({"type": "volpath", "max_depth": -1}), spp, seed)


def dtemission_image(scene, spp, seed=0):
    """The delta-tracking emission estimator on the same scene: I of the model."""
    import mitsuba as mi
    return mc_image(scene, mi.load_dict({"type": "dtemission"}), spp, seed)
