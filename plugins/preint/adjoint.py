"""Derivatives of a preint image with respect to the medium's parameters.

The chain, from the parameters to the pixel::

    tf_color, tf_extinction, extinction_scale --> the N-entry TF --> the mode's tables --+
    data (the normalised scalar) -------------------------------------------------------+--> the march

Each arrow is differentiated where it is cheapest:

* The march (``compositing.AdjointComposite``): replayed, one local term per segment; the
  tables and the volume it reads are *leaves* here, so its gradients accumulate by
  scatter-add into table entries and voxels (the adjoint of a texture lookup).
* The tables: the 1-D ones (``tf``, ``nosa``, ``mean1d``: prefix sums of the N entries)
  have their tangents and adjoints written out in numpy (:func:`table_jvp`,
  :func:`table_vjp`); the full 2-D table has its own replay (:func:`full2d_backward`,
  :func:`full2d_forward`): its sliding-window recurrence is W(a) = C_a + t_a (W(a+1) - ...),
  whose adjoint runs the other way, lambda(a+1) = g(a+1) + t_a lambda(a), each step's local
  derivative taken by Dr.Jit inside a symbolic loop.
* The N-entry TF (:class:`Entries`): linear in the control values (the points are fixed),
  times the scale.  Its adjoint is accumulated into the parameters, and from them into
  whatever they were computed from, by one traversal.
* ``pre``: the classified volume is one more leaf, chained to the TF entries and the voxels
  by :class:`Classified` (a bincount per channel).

Forward mode runs the same chain with tangents: the leaves' tangents first, then the march.
Derivatives are float32 throughout (the variants are); the tests hold them to 2 % of
central finite differences and forward to reverse to 1e-4.

Empty-space skipping stays exact for derivatives except with respect to ``tf_extinction``:
a cell whose TF extinction is zero is skipped by the primal, yet raising a zero control
value makes it emit and absorb, so its derivative is not zero (d alpha / d kappa = d T on a
transparent segment).  The rule: with ``tf_extinction`` differentiated nothing is skipped;
with any other parameter (``tf_color``: kappa c = 0 there; ``extinction_scale``: scales a
zero; ``data``: kappa is zero on an open neighbourhood of the cell's values) skipping stays.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import tables
from .errors import PreintError
from .settings import require

#: The medium's parameters an image can be differentiated by.
DIFFERENTIABLE = ("data", "tf_color", "tf_extinction", "extinction_scale")
#: Largest full 2-D table differentiated: the adjoint keeps the recurrence's state per
#: step, (N + 1) x 2 (N - 1) x 3 doubles (200 MiB at 2048).
MAX_FULL2D_SIZE = 2048
#: table kind -> the largest table_size its adjoint takes
MAX_DIFF_TABLE_SIZE = {"full2d": MAX_FULL2D_SIZE}
#: the table kinds whose adjoint is the full 2-D table's replay (the others are 1-D)
FULL2D_KINDS = frozenset(MAX_DIFF_TABLE_SIZE)


def wanted(vol):
    """The names of the medium's parameters whose gradients are enabled; a parameter that
    cannot be differentiated raises, naming it."""
    with dr.resume_grad():
        on = [k for k in vol.PARAMETERS if dr.grad_enabled(getattr(vol, k))]
    for k in on:
        if k == "tf_points":
            raise PreintError("tf_points: the control points' positions are not differentiable (the tables "
                              "resample the TF at them); disable its gradient and differentiate tf_color / "
                              "tf_extinction")
        if k == "gradient_opacity":
            raise PreintError("gradient_opacity: not differentiable (its factor is held in a derivative pass); "
                              "disable its gradient")
        if k not in DIFFERENTIABLE:
            raise PreintError(f"{k}: gradients through single scattering are not available; differentiable: "
                              f"{', '.join(DIFFERENTIABLE)}")
    return on


def check_parameters(params):
    """Refuse a gradient-enabled parameter of ``params`` (mi.SceneParameters) that is not
    one of the tfmedium's differentiable ones: the camera's, an emitter's, a BSDF's would
    get a derivative of 0 without a word (the march differentiates the medium only)."""
    if params is None or not hasattr(params, "properties"):
        return
    with dr.resume_grad():
        for key, entry in params.properties.items():
            node = entry[2]
            if getattr(node, "is_tfmedium", False) and key.rsplit(".", 1)[-1] in DIFFERENTIABLE:
                continue
            try:
                on = dr.grad_enabled(params[key])
            except Exception:           # a value Mitsuba cannot hand out is not differentiated
                continue
            if on:
                raise PreintError(f"{key}: the preint integrator differentiates the tfmedium's "
                                  f"{', '.join(DIFFERENTIABLE[:-1])} and {DIFFERENTIABLE[-1]} only; "
                                  f"this parameter's gradient would be 0 (disable it)")


def check_integrator(settings, scene):
    """Refuse, in one line, what the adjoint does not cover (``settings``: the integrator's)."""
    from . import surfaces
    require("gradients", settings)
    medium = _medium_of(scene)
    if medium is not None and medium.gradient_opacity_on and "data" in wanted(medium):
        raise PreintError("data: gradients with respect to the voxels are not available with a gradient_opacity "
                          "(the factor, which depends on them, is held); differentiate the TF")
    if surfaces.opaque_surfaces(scene):
        raise PreintError("gradients: the scene has opaque surfaces (their shadow rays are not "
                          "differentiated); render the volume alone")
    from .exact import MAX_GRAD_POINTS
    if settings.exact and medium is not None and len(medium.tf.points) > MAX_GRAD_POINTS:
        raise PreintError(f"tf_points: gradients with the exact TF take at most {MAX_GRAD_POINTS} control points "
                          f"(the derivative pass unrolls a step per point), got {len(medium.tf.points)}; "
                          f"use tf_eval = 'table'")
    limit = MAX_DIFF_TABLE_SIZE.get(settings.classification.table_kind)
    if limit is not None and (settings.table_size or 0) > limit:
        raise PreintError(f"table_size: the full 2-D table is differentiated up to {limit}, got "
                          f"{settings.table_size}")


def _medium_of(scene):
    from .scene import find_tfmedium
    try:
        return find_tfmedium(scene, "gradients")
    except PreintError:
        return None


def _array(a, T=None):
    """A numpy array as a Dr.Jit array of its own (64-byte aligned) memory: Dr.Jit wraps a
    numpy buffer in place, and a kernel compiled for one alignment of its inputs misses the
    cache for the other (measured: a 40 ms compile on every gradient)."""
    T = T or mi.Float
    x = T(np.ascontiguousarray(a))
    x = dr.gather(T, x, dr.arange(mi.UInt32, dr.width(x)))
    dr.eval(x)
    return x


# -- the N-entry TF and the 1-D tables, linearised -------------------------------------------
class Entries:
    """The N-entry TF as a function of the parameters: kappa_j = scale sum_k W_jk ext_k,
    c_j = sum_k W_jk col_k, W the hat weights of np.interp at s_j (the points fixed); its
    tangent (``jvp``) and adjoint (``vjp``), in numpy (N and the points are small)."""

    def __init__(self, vol, n, s=None):
        """``s``: where the entries are (default N evenly spaced; the exact TF's entries are
        its own control points, W the identity)."""
        points = np.asarray(vol.tf_points, dtype=np.float64).ravel()
        s = np.linspace(0.0, 1.0, n) if s is None else np.asarray(s, dtype=np.float64)
        P = len(points)
        self.j0 = np.clip(np.searchsorted(points, s, side="right") - 1, 0, max(P - 2, 0))
        self.j1 = np.minimum(self.j0 + 1, P - 1)
        gap = np.where(points[self.j1] > points[self.j0], points[self.j1] - points[self.j0], 1.0)
        self.w = np.clip((s - points[self.j0]) / gap, 0.0, 1.0)
        self.P = P
        self.grey = len(vol.tf_color.shape) == 1
        with dr.suspend_grad():
            self.ext = np.asarray(vol.tf_extinction, dtype=np.float64).ravel()
            self.scale = float(np.asarray(vol.extinction_scale).ravel()[0])

    def _apply(self, x):
        return (1.0 - self.w)[:, None] * x[self.j0] + self.w[:, None] * x[self.j1]

    def _apply_T(self, g):
        out = np.zeros((self.P,) + g.shape[1:])
        np.add.at(out, self.j0, (1.0 - self.w)[:, None] * g)
        np.add.at(out, self.j1, self.w[:, None] * g)
        return out

    def jvp(self, d_ext, d_col, d_scale):
        """(dkappa, dcolor) of the tangents of tf_extinction, tf_color, extinction_scale."""
        raw = self._apply(self.ext[:, None])[:, 0]
        dk = self.scale * self._apply(d_ext.reshape(-1, 1))[:, 0] + d_scale * raw
        dc = self._apply(d_col.reshape(self.P, -1))
        return dk, (np.repeat(dc, 3, axis=1) if dc.shape[1] == 1 else dc)

    def vjp(self, g_kappa, g_color):
        """(g_ext, g_col, g_scale) of the gradients of the entries."""
        raw = self._apply(self.ext[:, None])[:, 0]
        g_ext = self.scale * self._apply_T(g_kappa[:, None])[:, 0]
        g_col = self._apply_T(g_color)
        return g_ext, (g_col.sum(axis=1) if self.grey else g_col), float(np.sum(g_kappa * raw))


def _trap(f, n):
    """tables._prefix_trapezoid with h = 1 / (N - 1)."""
    return tables._prefix_trapezoid(f, 1.0 / (n - 1))


def _trap_T(g, n):
    """The adjoint of _trap: f_i gets h/2 (sum_{j > i} g_j + sum_{j > i - 1, j >= 1} ...)."""
    tail = np.cumsum(g[::-1], axis=0)[::-1]          # tail[i] = sum_{j >= i} g_j
    out = np.zeros_like(g)
    out[:-1] += 0.5 * tail[1:] / (n - 1)             # f_i in bin i (j > i)
    out[1:] += 0.5 * tail[1:] / (n - 1)              # f_i in bin i - 1 (j >= i)
    return out


def _bin_mean_vjp(g_m, kappa, color):
    """(g_kappa, g_color) of the gradient g_m (N - 1, 3) of tables._bin_mean_kc, the exact
    bin mean of kappa c (bilinear in the entries)."""
    k0, k1, c0, c1 = kappa[:-1, None], kappa[1:, None], color[:-1], color[1:]
    g_k, g_c = np.zeros(len(kappa)), np.zeros((len(kappa), 3))
    g_k[:-1] += np.sum(g_m * (c0 / 3.0 + c1 / 6.0), axis=1)
    g_k[1:] += np.sum(g_m * (c1 / 3.0 + c0 / 6.0), axis=1)
    g_c[:-1] += g_m * (k0 / 3.0 + k1 / 6.0)
    g_c[1:] += g_m * (k1 / 3.0 + k0 / 6.0)
    return g_k, g_c


def _bin_mean_jvp(kappa, color, dk, dc):
    """The tangent of tables._bin_mean_kc."""
    return tables._bin_mean_kc(dk, color) + tables._bin_mean_kc(kappa, dc)


def _tf_jvp(kappa, color, d, dk, dc):
    return np.concatenate([dk[:, None], dc], axis=1)


def _nosa_jvp(kappa, color, d, dk, dc):
    n = len(kappa)
    dK = np.zeros((n, 3))
    dK[1:] = np.cumsum(_bin_mean_jvp(kappa, color, dk, dc), axis=0) / (n - 1)
    return np.concatenate([_trap(dk[:, None], n), dK], axis=1)


def _mean1d_jvp(kappa, color, d, dk, dc):
    n = len(kappa)
    e = np.exp(-kappa * d)
    op, dop = 1.0 - e, d * e * dk
    return np.concatenate([_trap(dop[:, None], n), _trap(dc * op[:, None] + color * dop[:, None], n)], axis=1)


def _tf_vjp(kappa, color, d, g):
    return g[:, 0].copy(), g[:, 1:].copy()


def _nosa_vjp(kappa, color, d, g):
    n = len(kappa)
    # K_j = sum_{i < j} m_i / (N - 1): g_m_i = sum_{j > i} g_K_j / (N - 1)
    g_m = np.cumsum(g[::-1, 1:], axis=0)[::-1][1:] / (n - 1)          # (N - 1, 3)
    g_k, g_c = _bin_mean_vjp(g_m, kappa, color)
    return g_k + _trap_T(g[:, :1], n)[:, 0], g_c


def _mean1d_vjp(kappa, color, d, g):
    n = len(kappa)
    e = np.exp(-kappa * d)
    g_op = _trap_T(g[:, :1], n)[:, 0]
    g_cop = _trap_T(g[:, 1:], n)                                       # of c op, (N, 3)
    g_op += np.sum(g_cop * color, axis=1)
    return g_op * d * e, g_cop * (1.0 - e)[:, None]


#: The 1-D tables' tangents and adjoints by table kind (tables.py's ``tf``, ``nosa``, ``mean1d``)
TABLE_JVP = {"tf": _tf_jvp, "nosa": _nosa_jvp, "mean1d": _mean1d_jvp}
TABLE_VJP = {"tf": _tf_vjp, "nosa": _nosa_vjp, "mean1d": _mean1d_vjp}


def table_jvp(kind, kappa, color, d, dk, dc):
    """The tangent (N, 4) of a 1-D table."""
    if kind not in TABLE_JVP:
        raise PreintError(f"gradients: no tangent for table kind '{kind}'")
    return TABLE_JVP[kind](kappa, color, d, dk, dc)


def table_vjp(kind, kappa, color, d, g):
    """(g_kappa, g_color) of the gradient g (N, 4) of a 1-D table."""
    if kind not in TABLE_VJP:
        raise PreintError(f"gradients: no adjoint for table kind '{kind}'")
    return TABLE_VJP[kind](kappa, color, d, g)


# -- the full 2-D table's replay -----------------------------------------------------------
def _window_leaves(kappa, color):
    with dr.resume_grad():
        arrays = [_array(a, mi.Float64) for a in tables.window_arrays(kappa, color)]
        for a in arrays:
            dr.enable_grad(a)
    return arrays


def _bins_vjp(g_arrays, kappa, color):
    """The adjoint of tables.window_arrays (the layout linear in the bins kbar, Kbar, which
    are linear and bilinear in the entries): (g_kappa, g_color), numpy."""
    n = len(kappa)
    nb, L = n - 1, 2 * n
    g_kb, g_S, g_K = g_arrays[0], g_arrays[1], g_arrays[2:]
    # S_dir[i] = sum_{j < i} kb_dir[j]: the adjoint of an exclusive prefix sum is the
    # reversed one, g_kb_dir[j] += sum_{i > j} g_S_dir[i]
    for o_b, o_S in ((0, 0), (L, L + 1)):
        gS = g_S[o_S:o_S + L + 1]
        g_kb[o_b:o_b + L] += np.cumsum(gS[::-1])[::-1][1:]
    g_kbar = g_kb[:nb] + g_kb[L:L + nb][::-1]
    g_Kbar = np.stack([g_K[c][:nb] + g_K[c][L:L + nb][::-1] for c in range(3)], axis=1)
    g_kappa, g_color = _bin_mean_vjp(g_Kbar, kappa, color)
    g_kappa[:-1] += 0.5 * g_kbar
    g_kappa[1:] += 0.5 * g_kbar
    return g_kappa, g_color


def full2d_backward(kappa, color, d, g):
    """(g_kappa, g_color): the adjoint of tables.full2d_table (no back channels) for the
    table gradient ``g`` (N, N, 4), by replaying its recurrence the other way."""
    n = len(kappa)
    nb = n - 1
    lanes = tables.window_lanes(n, d)
    width = 2 * nb
    leaves = _window_leaves(kappa, color)
    with dr.suspend_grad():
        # the primal recurrence once more, keeping W(a) of every step: the adjoint needs
        # W(a + 1) at step a and runs from a = 0 up; row n stays W(n) = 0
        rec = dr.zeros(mi.Float64, (n + 1) * width * 3)
        lane = dr.arange(mi.UInt32, width)

        def body(a, *state):
            W, _, _, new, _ = tables.window_step(a, state, leaves, lanes)
            for c in range(3):
                dr.scatter(rec, W[c], (mi.UInt32(a) * width + lane) * 3 + c)
            return (a - 1, *new)
        dr.while_loop((dr.full(mi.Int32, nb, width), *[dr.zeros(mi.Float64, width)] * 3),
                      lambda a, *s: a >= 0, body, label="preint_table_record")
        G = _array(np.asarray(g, dtype=np.float64).ravel(), mi.Float64)

        def adjoint(a, *carry):
            valid, entry = tables.window_entry(a, lanes, n)
            g_a = [dr.gather(mi.Float64, G, mi.UInt32(entry) * 4 + c, valid) for c in range(4)]
            lam = [g_a[c] + carry[c] for c in range(3)]
            nxt = (mi.UInt32(a + 1) * width + lane) * 3
            W_next = [dr.gather(mi.Float64, rec, nxt + c) for c in range(3)]
            with dr.resume_grad():
                W, alpha, t_a, _, _ = tables.window_step(a, W_next, leaves, lanes)
                dr.backward_from(lam[0] * W[0] + lam[1] * W[1] + lam[2] * W[2] + g_a[3] * alpha,
                                 flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad)
                t_a = dr.detach(t_a)
            return (a + 1, *[t_a * l for l in lam])
        dr.while_loop((dr.zeros(mi.Int32, width), *[dr.zeros(mi.Float64, width)] * 3),
                      lambda a, *s: a <= nb, adjoint, label="preint_table_adjoint")
    g_arrays = [np.array(dr.grad(a), dtype=np.float64) for a in leaves]
    g_kappa, g_color = _bins_vjp(g_arrays, kappa, color)
    # the diagonal: alpha = 1 - exp(-kappa d), C = c alpha
    i = np.arange(n)
    gd = np.asarray(g, dtype=np.float64)[i, i]
    alpha = -np.expm1(-kappa * d)
    g_kappa += (gd[:, 3] + np.sum(gd[:, :3] * color, axis=1)) * d * np.exp(-kappa * d)
    g_color += gd[:, :3] * alpha[:, None]
    return g_kappa, g_color


def full2d_forward(kappa, color, d, dkappa, dcolor):
    """The tangent (N, N, 4) of tables.full2d_table for entry tangents (dkappa, dcolor):
    the recurrence run forward with W and its tangent dW = (local) + t_a dW(a + 1)."""
    n = len(kappa)
    nb = n - 1
    lanes = tables.window_lanes(n, d)
    width = 2 * nb
    leaves = _window_leaves(kappa, color)
    # the bins' tangents: the layout is linear in (kbar, Kbar); Kbar is bilinear
    tangents = tables.window_layout(0.5 * (dkappa[:-1] + dkappa[1:]), _bin_mean_jvp(kappa, color, dkappa, dcolor))
    for a, t in zip(leaves, tangents):
        dr.set_grad(a, _array(t, mi.Float64))
    out = dr.zeros(mi.Float, n * n * 4)
    with dr.suspend_grad():
        def body(a, *state):
            W_state, dW_state = state[:3], state[3:]
            with dr.resume_grad():
                W, alpha, t_a, _, _ = tables.window_step(a, W_state, leaves, lanes)
                dW_loc = dr.forward_to(*W, alpha, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad)
                W, t_a = [dr.detach(w) for w in W], dr.detach(t_a)
            dW = [dW_loc[c] + t_a * dW_state[c] for c in range(3)]
            valid, entry = tables.window_entry(a, lanes, n)
            for c, v in enumerate(dW + [dW_loc[3]]):
                dr.scatter(out, mi.Float(v), entry * 4 + c, valid)
            return (a - 1, *W, *dW)
        dr.while_loop((dr.full(mi.Int32, nb, width), *[dr.zeros(mi.Float64, width)] * 6),
                      lambda a, *s: a >= 0, body, label="preint_table_tangent")
    t = np.array(out, dtype=np.float64).reshape(n, n, 4)
    i = np.arange(n)
    e = np.exp(-kappa * d)
    da = d * e * dkappa
    t[i, i, 3] = da
    t[i, i, :3] = dcolor * (-np.expm1(-kappa * d))[:, None] + color * da[:, None]
    return t


class Classified:
    """pre's classified volume [kappa, kappa c](s_v) per voxel, the N-entry TF read at each
    voxel's s by linear interpolation (as the classifier's texture reads it), linearised
    in numpy: one bincount per channel instead of a scatter-add from every voxel into N
    entries (measured 300 ms at 93 x 64 x 64 in Dr.Jit)."""

    def __init__(self, s, kappa, color, points=None):
        """``points``: where kappa and color are given (default N evenly spaced entries; the
        exact TF: its control points, the end values held outside them)."""
        n = len(kappa)
        s = s.astype(np.float64).ravel()
        if points is None:
            points = np.linspace(0.0, 1.0, n)
        if n == 1:
            points, kappa, color = np.array([0.0, 1.0]), np.repeat(kappa, 2), np.repeat(color, 2, axis=0)
        m = len(points)
        self.j = np.clip(np.searchsorted(points, s, side="right") - 1, 0, m - 2)
        width = points[self.j + 1] - points[self.j]
        self.f = np.clip((s - points[self.j]) / width, 0.0, 1.0)
        # the clamps' derivative is 0 outside (the held ends, and [0, 1])
        self.inside = (s > max(points[0], 0.0)) & (s < min(points[-1], 1.0))
        self.n, self.kappa, self.color = n, kappa, color
        lerp = lambda a: (1.0 - self.f)[:, None] * a[self.j] + self.f[:, None] * a[self.j + 1]
        self.k_s = lerp(kappa[:, None])[:, 0]
        self.c_s = lerp(color)
        self.dk_ds = (kappa[self.j + 1] - kappa[self.j]) / width * self.inside
        self.dc_ds = (color[self.j + 1] - color[self.j]) * (self.inside / width)[:, None]
        self.j1 = np.minimum(self.j + 1, n - 1)     # one control point: both entries are it
        self.j = np.minimum(self.j, n - 1)

    def vjp(self, g):
        """(g_kappa, g_color, g_s) of the gradient g (voxels, 4)."""
        g_ks = g[:, 0] + np.sum(g[:, 1:] * self.c_s, axis=1)
        g_cs = g[:, 1:] * self.k_s[:, None]
        spread = lambda v: np.bincount(self.j, (1.0 - self.f) * v, self.n) + np.bincount(self.j1, self.f * v, self.n)
        g_k = spread(g_ks)
        g_c = np.stack([spread(g_cs[:, c]) for c in range(3)], axis=1)
        g_s = g_ks * self.dk_ds + np.sum(g_cs * self.dc_ds, axis=1)
        return g_k, g_c, g_s

    def jvp(self, dk, dc, ds):
        """The tangent (voxels, 4) for entry tangents (dk, dc) and voxel tangents ds."""
        lerp = lambda a: (1.0 - self.f)[:, None] * a[self.j] + self.f[:, None] * a[self.j1]
        dks = lerp(dk[:, None])[:, 0] + self.dk_ds * ds
        dcs = lerp(dc) + self.dc_ds * ds[:, None]
        return np.concatenate([dks[:, None], dks[:, None] * self.c_s + self.k_s[:, None] * dcs], axis=1)


def leaf_vjp(kind, kappa, color, d, g):
    """(g_kappa, g_color) of a table leaf's gradient g (flat): the full 2-D table's replay, or
    a 1-D table's adjoint."""
    n = len(kappa)
    if kind in FULL2D_KINDS:
        return full2d_backward(kappa, color, d, g.reshape(n, n, 4))
    return table_vjp(kind, kappa, color, d, g.reshape(n, 4))


def leaf_jvp(kind, kappa, color, d, dk, dc):
    """The tangent of a table leaf: the full 2-D table's, or a 1-D table's."""
    if kind in FULL2D_KINDS:
        return full2d_forward(kappa, color, d, dk, dc)
    return table_jvp(kind, kappa, color, d, dk, dc)


# -- one differentiable classification -------------------------------------------------------
class DiffTables:
    """The leaves a Classifier reads in an adjoint march, and the chain from them back to the
    medium's parameters (``backward``) or from the parameters' tangents to them (``forward``).
    Pass it to a classifier, ``Mode(..., ad=this)``: the classifier then asks it for its tables."""

    def __init__(self, vol, wrt, mode):
        """``mode``: the classification's class (``classify.MODES``)."""
        self.vol, self.wrt = vol, set(wrt)
        self.pre_mode = mode.classifies_voxels
        self.leaves = {}          # kind -> (leaf TensorXf, n, d)
        self.linear = None        # the exact TF's leaves (kappa, [c_r, c_g, c_b]) per control point
        self.pre = None           # the leaf of pre's classified volume
        self.data_leaf = None
        #: the field the derivative pass's march reads (the data leaf's), or None: the medium's
        self.field = None

    # the classifier's side
    def table(self, kind, tf, n, d=None, max_bytes=tables.DEFAULT_MAX_TABLE_BYTES):
        t = tables.get_table(kind, tf, n, d, max_bytes)
        with dr.resume_grad():
            leaf = mi.TensorXf(_array(np.asarray(t, dtype=np.float32).ravel()), shape=t.shape)
            dr.enable_grad(leaf)
        self.leaves[kind] = (leaf, n, d)
        return leaf

    def linear_tf(self, tf):
        """The exact TF (exact.LinearTF) whose control values are leaves (unrolled walks)."""
        from .exact import LinearTF
        with dr.resume_grad():
            kappa = _array(tf.extinction.astype(np.float32))
            color = [_array(tf.color[:, i].astype(np.float32)) for i in range(3)]
            for x in [kappa] + color:
                dr.enable_grad(x)
            self.linear = (kappa, color)
        # the walks meet the scalar's values only (trilinear interpolation stays inside them)
        s = np.asarray(self.vol.scalar)
        return LinearTF(tf, kappa, mi.Color3f(*color), unrolled=True, s_range=(float(s.min()), float(s.max())),
                        branched="data" not in self.wrt)

    def _entries(self):
        """(Entries, kappa, color, points): what the leaves' gradients are per entry of."""
        tf = self.vol.tf
        if self.linear is not None:
            return Entries(self.vol, None, s=tf.points), tf.extinction, tf.color, tf.points
        n = self.leaves["tf"][1]            # every table of a classifier has its N entries
        kappa, color = tf.sample(n)
        return Entries(self.vol, n), kappa, color, None

    def classified(self, vox):
        """pre: the classified volume as a leaf (chained by ``Classified``)."""
        with dr.resume_grad():
            leaf = mi.Float(dr.detach(vox))
            dr.enable_grad(leaf)
        self.pre = leaf
        return leaf

    def data(self):
        """The voxels the march reads as a leaf when ``data`` is differentiated, else None (the
        medium's own field: an 8- or 16-bit volume's texels are bytes, with no ``data``)."""
        return self.data_leaf.array if self.data_leaf is not None else None

    def __enter__(self):
        """The scalar field of the data leaf, for the pass's classifier to read (``field``),
        when the voxels are differentiated; the medium's own field is left as it is."""
        if "data" in self.wrt and not self.pre_mode:
            from .texture import Field
            with dr.resume_grad():            # (enable_grad is a no-op while suspended)
                self.data_leaf = mi.TensorXf(dr.detach(self.vol.data))
                dr.enable_grad(self.data_leaf)
                self.field = Field(self.data_leaf, "float32")
        return self

    def __exit__(self, *exc):
        self.field = None

    # the chain
    PARAMS = ("tf_extinction", "tf_color", "extinction_scale")

    def backward(self):
        """Chain the leaves' gradients (accumulated by the march) to the parameters: numpy
        adjoints of the tables and the TF, accumulated into the parameters and propagated
        from there in one traversal (as Mitsuba's render_backward does: they may depend on
        the user's own variables)."""
        dr.eval()                           # the march's scatter-adds into the leaves
        entries, kappa, color, points = self._entries()
        n = len(kappa)
        with dr.resume_grad():
            g_k, g_c, g_s = np.zeros(n), np.zeros((n, 3)), None
            if self.pre is not None:        # pre's volume -> the N-entry TF and the voxels
                g_k, g_c, g_s = Classified(self.vol.scalar, kappa, color, points).vjp(
                    np.asarray(dr.grad(self.pre), dtype=np.float64).reshape(-1, 4))
            if self.linear is not None:     # the exact TF's control values themselves
                g_k = g_k + np.asarray(dr.grad(self.linear[0]), dtype=np.float64)
                g_c = g_c + np.stack([np.asarray(dr.grad(x), dtype=np.float64) for x in self.linear[1]], axis=1)
            for kind, (leaf, _, d) in self.leaves.items():
                g = np.asarray(dr.grad(leaf), dtype=np.float64)
                if not np.any(g):
                    continue
                gk, gc = leaf_vjp(kind, kappa, color, d, g)
                g_k, g_c = g_k + gk, g_c + gc
            seeds = []
            if np.any(g_k) or np.any(g_c):
                g_ext, g_col, g_scale = entries.vjp(g_k, g_c)
                for name, g in zip(self.PARAMS, (g_ext, g_col, np.array([g_scale]))):
                    x = getattr(self.vol, name)
                    if dr.grad_enabled(x):
                        seeds.append((x.array if isinstance(x, mi.TensorXf) else x, _array(g.astype(np.float32).ravel())))
            data = getattr(self.vol, "data", None)          # none: an 8- or 16-bit volume's bytes
            if self.data_leaf is not None and dr.grad_enabled(data):
                seeds.append((data.array, dr.grad(self.data_leaf.array)))
            if g_s is not None and data is not None and dr.grad_enabled(data):
                seeds.append((data.array, _array(g_s.astype(np.float32))))
            for x, g in seeds:
                dr.accum_grad(x, g)
                dr.enqueue(dr.ADMode.Backward, x)
            if seeds:
                dr.traverse(dr.ADMode.Backward)

    def forward(self):
        """Set the leaves' gradients to the tangents the parameters' tangents give them."""
        entries, kappa, color, points = self._entries()
        with dr.resume_grad():
            def tangent(name):
                x = getattr(self.vol, name)
                if not dr.grad_enabled(x):
                    return np.zeros(dr.width(x))
                return np.asarray(dr.forward_to(x, flags=dr.ADFlag.ClearNone | dr.ADFlag.AllowNoGrad),
                                  dtype=np.float64).ravel() * np.ones(dr.width(x))
            dk, dc = entries.jvp(tangent("tf_extinction"), tangent("tf_color"), tangent("extinction_scale")[0])
            if self.linear is not None:
                dr.set_grad(self.linear[0], _array(dk.astype(np.float32)))
                for i, x in enumerate(self.linear[1]):
                    dr.set_grad(x, _array(dc[:, i].astype(np.float32)))
            for kind, (leaf, _, d) in self.leaves.items():
                t = leaf_jvp(kind, kappa, color, d, dk, dc)
                dr.set_grad(leaf, mi.TensorXf(_array(np.asarray(t, dtype=np.float32).ravel()), shape=leaf.shape))
            if self.data_leaf is not None or self.pre is not None:
                # an 8- or 16-bit volume publishes no data (its bytes): no voxel tangent
                ds = tangent("data") if hasattr(self.vol, "data") else np.zeros(self.vol.scalar.size)
            if self.data_leaf is not None:
                dr.set_grad(self.data_leaf, mi.TensorXf(_array(ds.astype(np.float32)), shape=self.data_leaf.shape))
            if self.pre is not None:
                t = Classified(self.vol.scalar, kappa, color, points).jvp(dk, dc, ds)
                dr.set_grad(self.pre, _array(t.astype(np.float32).ravel()))
