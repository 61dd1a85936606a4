"""Derivatives of a preint image with respect to the medium's parameters.

The chain, from the parameters to the pixel::

    tf_color, tf_extinction, extinction_scale --> the N-entry TF --> the mode's tables --+
    data (the normalised scalar) -------------------------------------------------------+--> the march

Each arrow is differentiated where it is cheapest:

* The march (``compositing.AdjointComposite``): replayed, one local term per segment; the
  tables and the volume it reads are *leaves* here, so its gradients accumulate by
  scatter-add into table entries and voxels (the adjoint of a texture lookup).
* The tables: the 1-D ones (``tf``, ``nosa``, ``mean1d``) are rebuilt as Dr.Jit graphs of
  the N-entry TF (prefix sums, differentiable); the full 2-D table has its own replay
  (:func:`full2d_backward`, :func:`full2d_forward`): its sliding-window recurrence is
  W(a) = C_a + t_a (W(a+1) - ...), whose adjoint runs the other way,
  lambda(a+1) = g(a+1) + t_a lambda(a), each step's local derivative taken by Dr.Jit.
* The N-entry TF: linear in the control values (the points are fixed), times the scale.

Forward mode runs the same chain with tangents: the tables' tangents first, set on the
leaves, then the march.  ``pre`` classifies the voxels through the TF leaf: its classified
volume is one more leaf, chained back through that classification.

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

#: The medium's parameters an image can be differentiated by.
DIFFERENTIABLE = ("data", "tf_color", "tf_extinction", "extinction_scale")
#: Largest full 2-D table differentiated: the adjoint keeps the recurrence's state per
#: step, (N + 1) x 2 (N - 1) x 3 doubles (200 MiB at 2048).
MAX_FULL2D_SIZE = 2048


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
        if k not in DIFFERENTIABLE:
            raise PreintError(f"{k}: gradients through single scattering are not available; differentiable: "
                              f"{', '.join(DIFFERENTIABLE)}")
    return on


def check_integrator(integrator, scene):
    """Refuse, in one line, what the adjoint does not cover."""
    from . import surfaces
    if integrator.phong is not None or integrator.iso is not None:
        raise PreintError("shading: gradients are available for unlit renders only (shading 'none', no "
                          "iso_values)")
    if integrator.scattering != "none":
        raise PreintError("scattering: gradients are available without single scattering only")
    if surfaces.opaque_surfaces(scene):
        raise PreintError("gradients: the scene has opaque surfaces (their shadow rays are not "
                          "differentiated); render the volume alone")
    if integrator.mode == "preint" and (integrator.table_size or 0) > MAX_FULL2D_SIZE:
        raise PreintError(f"table_size: the full 2-D table is differentiated up to {MAX_FULL2D_SIZE}, got "
                          f"{integrator.table_size}")


# -- the N-entry TF as a graph of the parameters ----------------------------------------
def tf_entries(vol, n):
    """(kappa, [c_r, c_g, c_b]) at s_j = j / (N - 1), Dr.Jit graphs of tf_extinction,
    tf_color and extinction_scale (the points fixed): np.interp as gathers and lerps."""
    points = np.asarray(vol.tf_points, dtype=np.float64).ravel()
    s = np.linspace(0.0, 1.0, n)
    P = len(points)
    j0 = np.clip(np.searchsorted(points, s, side="right") - 1, 0, max(P - 2, 0))
    j1 = np.minimum(j0 + 1, P - 1)
    gap = np.where(points[j1] > points[j0], points[j1] - points[j0], 1.0)
    w = mi.Float(np.clip((s - points[j0]) / gap, 0.0, 1.0).astype(np.float32))
    i0, i1 = mi.UInt32(j0.astype(np.uint32)), mi.UInt32(j1.astype(np.uint32))
    ext, col = vol.tf_extinction.array, vol.tf_color.array
    lerp = lambda a, k0, k1: dr.lerp(dr.gather(mi.Float, a, k0), dr.gather(mi.Float, a, k1), w)
    kappa = lerp(ext, i0, i1) * vol.extinction_scale
    grey = len(vol.tf_color.shape) == 1
    color = [lerp(col, i0, i1) if grey else lerp(col, 3 * i0 + c, 3 * i1 + c) for c in range(3)]
    return kappa, color


def _prefix_trapezoid(f, n):
    """F_j = int_0^{s_j} f (f linear between entries), differentiable."""
    j = dr.arange(mi.UInt32, n)
    last = j + 1 < n
    b = 0.5 * (f + dr.gather(mi.Float, f, dr.minimum(j + 1, n - 1))) / (n - 1)
    return dr.prefix_sum(dr.select(last, b, 0.0))


def table_graph(kind, kappa, color, n, d):
    """The four channels of a 1-D table as graphs of the N-entry TF (tables.py's formulas)."""
    if kind == "tf":
        return [kappa] + color
    if kind == "nosa":
        j = dr.arange(mi.UInt32, n)
        nxt = dr.minimum(j + 1, n - 1)
        k1 = dr.gather(mi.Float, kappa, nxt)
        K = []
        for c in color:
            c1 = dr.gather(mi.Float, c, nxt)
            mean = (kappa * c + k1 * c1) / 3.0 + (kappa * c1 + k1 * c) / 6.0     # exact bin mean of kappa c
            K.append(dr.prefix_sum(dr.select(j + 1 < n, mean / (n - 1), 0.0)))
        return [_prefix_trapezoid(kappa, n)] + K
    if kind == "mean1d":
        opacity = 1.0 - dr.exp(-kappa * d)
        return [_prefix_trapezoid(opacity, n)] + [_prefix_trapezoid(c * opacity, n) for c in color]
    raise PreintError(f"gradients: no graph for table kind '{kind}'")


# -- the full 2-D table's replay -----------------------------------------------------------
def _window_leaves(kappa, color):
    with dr.resume_grad():
        arrays = [mi.Float64(a) for a in tables.window_arrays(kappa, color)]
        for a in arrays:
            dr.enable_grad(a)
    return arrays


def _bins_vjp(g_arrays, kappa, color):
    """The adjoint of tables.window_arrays (linear in the bins kbar, Kbar, which are linear
    and bilinear in the entries): (g_kappa, g_color), numpy."""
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
    g_kappa = np.zeros(n)
    g_color = np.zeros((n, 3))
    g_kappa[:-1] += 0.5 * g_kbar
    g_kappa[1:] += 0.5 * g_kbar
    k0, k1 = kappa[:-1, None], kappa[1:, None]
    c0, c1 = color[:-1], color[1:]
    g_kappa[:-1] += np.sum(g_Kbar * (c0 / 3.0 + c1 / 6.0), axis=1)
    g_kappa[1:] += np.sum(g_Kbar * (c1 / 3.0 + c0 / 6.0), axis=1)
    g_color[:-1] += g_Kbar * (k0 / 3.0 + k1 / 6.0)
    g_color[1:] += g_Kbar * (k1 / 3.0 + k0 / 6.0)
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
        G = mi.Float64(np.ascontiguousarray(g, dtype=np.float64).ravel())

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
    # the bins' tangents: window_arrays is linear in (kbar, Kbar); Kbar is bilinear
    k0, k1, c0, c1 = kappa[:-1, None], kappa[1:, None], color[:-1], color[1:]
    dk0, dk1, dc0, dc1 = dkappa[:-1, None], dkappa[1:, None], dcolor[:-1], dcolor[1:]
    dKbar = (dk0 * c0 + k0 * dc0 + dk1 * c1 + k1 * dc1) / 3.0 + (dk0 * c1 + k0 * dc1 + dk1 * c0 + k1 * dc0) / 6.0
    tangents = _linear_window_arrays(0.5 * (dkappa[:-1] + dkappa[1:]), dKbar, n)
    for a, t in zip(leaves, tangents):
        dr.set_grad(a, mi.Float64(t))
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


def _linear_window_arrays(kbar, Kbar, n):
    """tables.window_arrays' layout of given bins (it is linear in them)."""
    nb, L = n - 1, 2 * n

    def padded(kb, Kb):
        kp = np.zeros(L); kp[:nb] = kb
        Kp = np.zeros((L, 3)); Kp[:nb] = Kb
        return kp, Kp, np.concatenate([[0.0], np.cumsum(kp)])

    up, down = padded(kbar, Kbar), padded(kbar[::-1], Kbar[::-1])
    return [np.concatenate([up[0], down[0]]), np.concatenate([up[2], down[2]])] + \
        [np.concatenate([up[1][:, c], down[1][:, c]]) for c in range(3)]


# -- one differentiable classification -------------------------------------------------------
class DiffTables:
    """The leaves a Classifier reads in an adjoint march, and the chain from them back to the
    medium's parameters (``backward``) or from the parameters' tangents to them (``forward``).
    Pass it to ``Classifier(..., ad=this)``: the classifier then asks it for its tables."""

    def __init__(self, vol, wrt):
        self.vol, self.wrt = vol, set(wrt)
        self.leaves = {}          # kind -> (leaf TensorXf, n, d)
        self.pre = None           # (graph, leaf) of pre's classified volume
        self.data_leaf = None
        self._s_tex = None

    # the classifier's side
    def table(self, kind, tf, n, d=None, max_bytes=tables.DEFAULT_MAX_TABLE_BYTES):
        t = tables.get_table(kind, tf, n, d, max_bytes)
        with dr.resume_grad():
            leaf = mi.TensorXf(np.ascontiguousarray(t, dtype=np.float32))
            dr.enable_grad(leaf)
        self.leaves[kind] = (leaf, n, d)
        return leaf

    def data(self):
        """The voxels the march reads: a leaf when ``data`` is differentiated."""
        return self.data_leaf.array if self.data_leaf is not None else dr.detach(self.vol.data.array)

    def classified(self, vox):
        """pre: the classified volume, graph of the TF leaf (and the voxels), as a leaf."""
        with dr.resume_grad():
            leaf = mi.Float(dr.detach(vox))
            dr.enable_grad(leaf)
        self.pre = (vox, leaf)
        return leaf

    def __enter__(self):
        """Point the medium's scalar field at the data leaf while the march runs."""
        if "data" in self.wrt:
            self._s_tex = self.vol.s_tex
            with dr.resume_grad():            # (enable_grad is a no-op while suspended)
                self.data_leaf = mi.TensorXf(dr.detach(self.vol.data))
                dr.enable_grad(self.data_leaf)
                self.vol.s_tex = mi.Texture3f(self.data_leaf, filter_mode=dr.FilterMode.Linear,
                                              wrap_mode=dr.WrapMode.Clamp)
        return self

    def __exit__(self, *exc):
        if self._s_tex is not None:
            self.vol.s_tex, self._s_tex = self._s_tex, None

    # the chain
    def _entries(self, n):
        with dr.resume_grad():
            return tf_entries(self.vol, n)

    def backward(self):
        """Chain the leaves' gradients (accumulated by the march) to the parameters."""
        dr.eval()                           # the march's scatter-adds into the leaves
        if self.pre is not None:            # pre's volume -> the TF leaf and the voxels
            vox, leaf = self.pre
            with dr.resume_grad():
                dr.backward_from(vox * dr.grad(leaf), flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        with dr.resume_grad():
            total = mi.Float(0.0)
            for kind, (leaf, n, d) in self.leaves.items():
                g = np.asarray(dr.grad(leaf), dtype=np.float64)
                if not np.any(g):
                    continue
                kappa, color = tf_entries(self.vol, n)
                if kind == "full2d":
                    tf = self.vol.tf
                    k_np, c_np = tf.sample(n)
                    g_k, g_c = full2d_backward(k_np, c_np, d, g.reshape(n, n, 4))
                    total += dr.sum(kappa * mi.Float(g_k)) + sum(dr.sum(color[c] * mi.Float(g_c[:, c]))
                                                                 for c in range(3))
                    continue
                g = g.reshape(n, 4)
                for ch, graph in enumerate(table_graph(kind, kappa, color, n, d)):
                    total += dr.sum(graph * mi.Float(g[:, ch]))
            if self.data_leaf is not None:
                total += dr.sum(self.vol.data.array * dr.grad(self.data_leaf.array))
            dr.backward_from(total, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)

    def forward(self):
        """Set the leaves' gradients to the tangents the parameters' tangents give them."""
        with dr.resume_grad():
            graphs, where = [], []
            for kind, (leaf, n, d) in self.leaves.items():
                kappa, color = tf_entries(self.vol, n)
                if kind == "full2d":
                    graphs += [kappa] + color
                else:
                    graphs += table_graph(kind, kappa, color, n, d)
                where.append((kind, len(graphs)))
            if self.data_leaf is not None:
                graphs.append(self.vol.data.array)
            tangents = dr.forward_to(*graphs, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad) if graphs else ()
            if len(graphs) == 1:
                tangents = (tangents,)
            tangents = [np.asarray(t, dtype=np.float64) * np.ones(dr.width(g)) for t, g in zip(tangents, graphs)]
            start = 0
            for kind, end in where:
                leaf, n, d = self.leaves[kind]
                ch = tangents[start:end]
                if kind == "full2d":
                    k_np, c_np = self.vol.tf.sample(n)
                    t = full2d_forward(k_np, c_np, d, ch[0], np.stack(ch[1:], axis=1))
                else:
                    t = np.stack(ch, axis=1)
                dr.set_grad(leaf, mi.TensorXf(np.ascontiguousarray(t, dtype=np.float32).reshape(leaf.shape)))
                start = end
            if self.data_leaf is not None:
                dr.set_grad(self.data_leaf, mi.TensorXf(tangents[-1].astype(np.float32).reshape(self.data_leaf.shape)))
            if self.pre is not None:
                vox, leaf = self.pre
                dr.set_grad(leaf, dr.forward_to(vox, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad))
