"""The one owner of the classification modes.

A :class:`Classifier` answers two questions for the integrator:

* ``fetch(p)``: what is stored per sample point ``p`` (unit-cube coordinates) --
  the scalar s, or for pre-classification the interpolated (kappa, kappa c);
* ``segment(f, b, dt)``: (C, alpha) of the segment of length dt (default: a whole
  one, d) between the front sample ``f`` and the back sample ``b`` (the formulas of
  ``shared/design/preintegration.md``, section 2);
* ``piece(cubic, dt, K)``: (C, alpha) of a cell piece whose value is a cubic in the ray
  parameter (``segments="cubic"``), as K linear parts.

Compositing does not care which mode produced (C, alpha).  Table modes are built
for the render's step ``d``; a shorter last segment dt uses
``alpha' = 1 - (1 - alpha)^(dt/d)`` and ``C' = C alpha' / alpha``.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import tables
from .errors import PreintError

MODES = ("post", "pre", "preint", "preint_nosa", "preint_1d")
#: Largest full 2-D table whose near-diagonal segments are integrated exactly (see segment)
EXACT_DIAGONAL_MAX_N = 16


_warned = set()


def _warn_under_resolution(tf, n):
    """Say so (once per TF and size) when N entries lose more than 5 % of the TF's
    extinction integral: a narrow peak between entries renders as nothing."""
    if (tf.key, n) in _warned:
        return
    _warned.add((tf.key, n))
    err, suggest = tables.under_resolution(tf, n)
    if err > 0.05:
        mi.Log(mi.LogLevel.Warn, f"table_size: {n} entries under-resolve the TF ({tf.source}): the "
               f"tabulated extinction integral is off by {100 * err:.0f} %; table_size {suggest} resolves "
               f"its narrowest feature")


def neighbour_pairs(t):
    """A table (..., N, C) as records of 2 C floats, entry [..., i] then [..., i + 1]
    (clamped at N - 1): a linear lookup along that axis is one packet gather of a record
    instead of a gather per channel and neighbour.  Gathered in Dr.Jit: its buffers are
    64-byte aligned and the copy runs on every core."""
    n, c = t.shape[-2], t.shape[-1]
    k = dr.arange(mi.UInt32, 2 * t.size)
    rec, ch = k // (2 * c), k % (2 * c)
    row, i = rec // n, rec % n
    src = row * n + dr.minimum(i + ch // c, n - 1)
    pairs = dr.gather(mi.Float, mi.Float(np.ascontiguousarray(t).ravel()), src * c + ch % c)
    dr.eval(pairs)
    return pairs


def _unit(x):
    """x clipped to [0, 1] with the derivative of x itself on the boundary (dr.clip's is
    zero there: a transparent segment's alpha = 0 would lose d alpha / d kappa)."""
    return dr.select(x < 0.0, 0.0, dr.select(x > 1.0, 1.0, x))


def _texture1d(table):
    return mi.Texture1f(table if isinstance(table, mi.TensorXf) else mi.TensorXf(table), filter_mode=dr.FilterMode.Linear,
                        wrap_mode=dr.WrapMode.Clamp)


class Classifier:
    def __init__(self, mode, medium, n, d, max_table_bytes=tables.DEFAULT_MAX_TABLE_BYTES, lit=False,
                 iso=None, scatter=False, tf=None, ad=None, cubic=False):
        """``cubic``: pieces of the exact cubic s(t) are asked for (``piece``).  ``ad``: an
        ``adjoint.DiffTables`` for a derivative pass: the tables (and pre's
        classified volume) are then its leaves, read through textures (differentiable)."""
        if mode not in MODES:
            raise PreintError(f"classification: unknown mode '{mode}' (one of {', '.join(MODES)})")
        self.mode, self.n, self.d = mode, int(n), float(d)
        self.medium = medium
        lit = lit or scatter
        self.lit = lit                # the back-weighted tables exist (lighting, isosurfaces, scattering)
        self.iso = iso                # (values, opacity, bisection steps) of the isosurfaces, or None
        self.shader = None            # a shading.Shader while a lit wavefront is marched
        self.ray_local = None         # (o, w) of that wavefront in unit-cube coordinates
        self.ambient = 1.0            # the volume's lighting factor when it is not lit
        self.volume_lit = False       # the volume shaded by the lights (else by ``ambient``)
        self.emission = True          # the TF's emission counts (off: scattering alone)
        self.in_scatter = None        # callable(p_world_t) -> in-scattered light factor, while marching
        # single scattering: the same tables built on the TF with the albedo as its colour,
        # lit by the in-scattered light (an emission of colour albedo kappa, interpolated
        # along the segment like the lighting)
        self.scatter = Classifier(mode, medium, n, d, max_table_bytes, lit=True, tf=medium.tf.albedo_tf()) \
            if scatter else None
        tf = tf or medium.tf
        table = ad.table if ad is not None else tables.get_table
        self.refetch = ad is not None and (mode == "pre" or "data" in ad.wrt)
        tf_tab = tables.get_table("tf", tf, n)
        self.tf_table = tf_tab
        _warn_under_resolution(tf, self.n)
        self.tf_tex = _texture1d(table("tf", tf, n))
        if mode == "pre":
            # Classify the voxels first (through the same N-entry TF), then interpolate;
            # in Dr.Jit (every core): a TF edit reclassifies the whole volume
            # one lane per output float, written in place, interleaved (kappa, kappa c): a
            # 512^3 volume in ~1.8 s, where four strided scatters took ~4.5 s (measured)
            medium.check_derived("classification pre", 16)
            s = ad.data() if ad is not None else medium.data.array
            j = dr.arange(mi.UInt32, 4 * dr.width(s))
            ch = j & 3
            with dr.suspend_grad():       # a derivative pass chains it itself (adjoint.Classified)
                kappa, c = self._tf(dr.gather(mi.Float, s, j >> 2))     # the N-entry TF every mode reads
                vox = kappa * dr.select(ch == 0, 1.0, dr.select(ch == 1, c.x, dr.select(ch == 2, c.y, c.z)))
            nz, ny, nx = medium.scalar.shape
            if ad is not None:
                vox = ad.classified(vox)
            self.vol_tex = mi.Texture3f(mi.TensorXf(vox, shape=(nz, ny, nx, 4)), filter_mode=dr.FilterMode.Linear,
                                        wrap_mode=dr.WrapMode.Clamp)
        elif mode == "preint":
            if lit:   # [C, alpha] and the back-weighted [C_b, A_b] of one build (lighting)
                t8 = tables.get_table("full2d_back", tf, n, d, 2 * max_table_bytes)
                t = np.ascontiguousarray(t8[..., :4])
                self.back_tex = mi.Texture2f(mi.TensorXf(np.ascontiguousarray(t8[..., 4:])),
                                             filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
            else:
                t = table("full2d", tf, n, d, max_table_bytes)
            if ad is not None:      # the plain texture: differentiable in its entries
                self.pairs, self.tex2 = None, mi.Texture2f(t, filter_mode=dr.FilterMode.Linear,
                                                           wrap_mode=dr.WrapMode.Clamp)
            elif 2 * t.nbytes <= max_table_bytes:
                # Entry (i_f, i_b) stored with its neighbour (i_f, i_b + 1): a bilinear
                # lookup is two 8-float gathers instead of four 4-float ones (frames
                # ~15 % faster, measured; for the 1-D TF texture it was slower)
                self.pairs, self.tex2 = neighbour_pairs(t), None
            else:   # no room for the copy: the plain texture, the same numbers
                self.pairs = None
                self.tex2 = mi.Texture2f(mi.TensorXf(t), filter_mode=dr.FilterMode.Linear,
                                         wrap_mode=dr.WrapMode.Clamp)
        # 1-D integral functions: T, K (nosa) or A, G (1d)
        if mode in ("preint_nosa", "preint_1d"):
            self.int_tex = _texture1d(table("mean1d", tf, n, d) if mode == "preint_1d"
                                      else table("nosa", tf, n))
        # cubic cell pieces: the integral function and its integrand in one lookup
        # (entry j with entry j + 1 in one record of 16 floats: a lookup is one packet
        # gather, not a gather per channel and neighbour)
        self.piece_pairs = None
        if cubic and mode in ("preint_nosa", "preint_1d"):
            self.piece_pairs = neighbour_pairs(tables.get_table(
                "mean1d_piece" if mode == "preint_1d" else "nosa_piece", tf, n, d if mode == "preint_1d" else None))
        # lighting: the back-weighted moments of the integral functions (shading.py)
        if lit and mode in ("preint_nosa", "preint_1d"):
            self.moment_tex = _texture1d(tables.get_table("mean1d_moment", tf, n, d) if mode == "preint_1d"
                                         else tables.get_table("nosa_moment", tf, n))

    # -- per sample ----------------------------------------------------------
    def fetch(self, p, t=None):
        """What a sample stores at unit-cube point p (ray parameter t): s, or (kappa, kappa c)
        for ``pre``; with a shader (lighting or isosurfaces) the record (that, L_c, L_w, t, s)
        with the lighting factors there (1 and 0 when the volume is not lit)."""
        if self.shader is not None:
            s, g = self.shader.fetch(p)
            if self.volume_lit:
                L_c, L_w = self.shader.light(t, g)
            else:
                L_c, L_w = mi.Color3f(self.ambient), mi.Color3f(0.0)
            record = ((self._stored(p) if self.mode == "pre" else s), L_c, L_w, mi.Float(t), s)
            if self.in_scatter is not None:
                scatter_value = self.scatter._stored(p) if self.mode == "pre" else s
                record = record + (scatter_value, self.in_scatter(t))
            return record
        return self._stored(p)

    def again(self, value, p):
        """A sample's value for a derivative pass's recomputation: fetched afresh at p when
        it depends on what is differentiated (pre's classified volume, the voxels)."""
        return self._stored(p) if self.refetch else value

    def _stored(self, p):
        if self.mode == "pre":
            v = self.vol_tex.eval(p)
            return mi.Vector4f(v[0], v[1], v[2], v[3])
        return self.medium.eval_scalar(p)

    def _u(self, s):
        return mi.Point1f(tables.coord(s, self.n))

    def _tf(self, s, active=True):
        """(kappa, c) of the N-entry TF at s (zero where not ``active``: no memory traffic
        there, and no scatter in a derivative pass)."""
        v = self.tf_tex.eval(self._u(s), active)
        return v[0], mi.Color3f(v[1], v[2], v[3])

    @property
    def positive_bins(self):
        """Per table bin [s_j, s_j+1]: does the N-entry kappa that every mode reads exceed
        zero anywhere on it (kappa is linear between entries)?  Empty-space skipping."""
        kappa = self.tf_table[:, 0]
        positive = (kappa[:-1] > 0) | (kappa[1:] > 0)
        if self.iso is not None:   # a cell whose range holds an iso value holds a surface
            edges = np.linspace(0.0, 1.0, self.n)
            for v in self.iso[0]:
                positive |= (edges[:-1] <= v) & (v <= edges[1:])
        return positive

    # -- per segment ---------------------------------------------------------
    def segment(self, s_f, s_b, dt=None):
        """(C, alpha) of a segment of length dt, or of a whole one (length d) by default:
        then the tables are read as they are, without rescaling.  Lit samples (tuples from
        ``fetch``) shade it: C = L_c,f C_f + L_c,b C_b + L_w,f A_f + L_w,b A_b, the segment's
        emission split into its front- and back-weighted parts (weights 1 - u and u along
        it) of the TF's colour (C) and of white (A): interpolated pre-integrated lighting."""
        if isinstance(s_f, tuple):
            if self.iso is not None:
                return self._iso_segment(s_f, s_b, dt)
            return self._lit_segment(s_f, s_b, dt)
        return self._segment(s_f, s_b, dt)

    def piece(self, cubic, dt, K):
        """(C, alpha) of a cell piece of length dt whose stored value is the cubic
        sum_k p_k u^k (u in [0, 1], ``segments="cubic"``), pre-integrated as K linear parts
        between its values at u = j / K and composited front to back.  The integral-function
        modes read F and its integrand once per point (K + 1 lookups, not 3 K: a part's back
        is the next one's front), take a part less than a bin long in s as the mean of the
        integrand at its ends (f is linear there)."""
        p0, p1, p2, p3 = cubic
        value = lambda j: ((p3 * (j / K) + p2) * (j / K) + p1) * (j / K) + p0
        C, T = mi.Color3f(0.0), mi.Float(1.0)
        length = dt / K
        # the table modes' parts are read for length d and the piece rescaled once (its parts
        # share one length); post, pre and preint_nosa take the length exactly
        rescale = self.mode in ("preint", "preint_1d")
        v_f = p0
        if self.piece_pairs is None:
            for j in range(1, K + 1):
                v_b = value(j)
                C_j, alpha_j = self.segment(v_f, v_b, None if rescale else length)
                C += T * C_j
                T *= 1.0 - alpha_j
                v_f = v_b
            return self._scaled(C, 1.0 - T, T, length / self.d) if rescale else (C, 1.0 - T)
        F_f = self._piece_lookup(v_f)
        for j in range(1, K + 1):
            v_b = value(j)
            F_b = self._piece_lookup(v_b)
            ds = v_b - v_f
            near = dr.abs(ds) < 1.0 / (self.n - 1)
            inv_ds = dr.rcp(dr.select(near, 1.0, ds))
            q = [dr.select(near, 0.5 * (F_f[4 + k] + F_b[4 + k]), (F_b[k] - F_f[k]) * inv_ds) for k in range(4)]
            if self.mode == "preint_nosa":       # exact in the length: no rescaling
                alpha_j = 1.0 - dr.exp(-q[0] * length)
                C += T * mi.Color3f(q[1], q[2], q[3]) * length
            else:
                alpha_j = _unit(q[0])
                C += T * mi.Color3f(q[1], q[2], q[3])
            T *= 1.0 - alpha_j
            v_f, F_f = v_b, F_b
        # (1 - alpha)^r of the piece is the product of its parts' (1 - alpha_j)^r
        return self._scaled(C, 1.0 - T, T, length / self.d) if rescale else (C, 1.0 - T)

    def _piece_lookup(self, s):
        """[F, f] at s, linear between entries (clamped), from the records of ``piece``."""
        n = self.n
        x = dr.clip(s, 0.0, 1.0) * (n - 1)
        j = dr.minimum(dr.floor(x), n - 2)
        u = x - j
        r = dr.gather(mi.ArrayXf, self.piece_pairs, mi.UInt32(j), shape=(16, dr.width(x)))
        return [dr.lerp(r[k], r[k + 8], u) for k in range(8)]

    def _lit_segment(self, f, b, dt):
        (v_f, Lc_f, Lw_f), (v_b, Lc_b, Lw_b) = f[:3], b[:3]
        C_f, C_b, A_f, A_b, alpha = self.parts(v_f, v_b, dt)
        C = Lc_f * C_f + Lc_b * C_b + Lw_f * A_f + Lw_b * A_b if self.emission else mi.Color3f(0.0)
        if len(f) > 5:      # single scattering: albedo-coloured emission lit by the in-scattered light
            S_f, S_b, _, _, _ = self.scatter.parts(f[5], b[5], dt)
            C += f[6] * S_f + b[6] * S_b
        return C, alpha

    @dr.syntax
    def _iso_segment(self, f, b, dt):
        """The segment with the first isosurface it crosses (pre-integrated isosurfaces,
        Engel, Kraus & Ertl 2001): a crossing is read off (s_f, s_b) -- at any step, so a
        thin shell is not lost between samples -- and the hit found by bisection on the
        trilinear field (to 1e-3 voxel); the volume before it, the shaded surface (the TF's
        colour at the iso value, ``iso_opacity``) and the volume after it composite front to
        back into one (C, alpha).  One surface per segment (the first along the ray)."""
        v_f, Lc_f, Lw_f, t_f, s_f = f[:5]
        v_b, Lc_b, Lw_b, t_b, s_b = b[:5]
        values, opacity, steps = self.iso
        up = s_b >= s_f
        lo_s, hi_s = dr.minimum(s_f, s_b), dr.maximum(s_f, s_b)
        v_iso = mi.Float(0.0)
        hit = mi.Bool(False)
        for v in values:          # ascending: going up the first is the smallest, going down the largest
            crosses = (lo_s < v) & (v <= hi_s) & (s_f != v)
            v_iso = dr.select(crosses & (~hit | ~up), v, v_iso)
            hit |= crosses
        C, alpha = self._lit_segment(f, b, dt)
        if hit:
            o, w = self.ray_local
            lo, hi, s_lo = mi.Float(t_f), mi.Float(t_b), mi.Float(s_f)
            for _ in range(steps):
                m = 0.5 * (lo + hi)
                s_m = self.medium.eval_scalar(o + m * w)
                same = (s_m - v_iso) * (s_lo - v_iso) > 0.0
                lo, s_lo = dr.select(same, m, lo), dr.select(same, s_m, s_lo)
                hi = dr.select(same, hi, m)
            t_hit = 0.5 * (lo + hi)
            p_hit = o + t_hit * w
            _, g = self.shader.fetch(p_hit)
            Ls_c, Ls_w = self.shader.light(t_hit, g)                 # the surface, always lit
            v_hit = self._stored(p_hit) if self.mode == "pre" else v_iso
            Lh_c = Ls_c if self.volume_lit else mi.Color3f(self.ambient)
            Lh_w = Ls_w if self.volume_lit else mi.Color3f(0.0)
            h = (v_hit, Lh_c, Lh_w, t_hit, v_iso)
            if len(f) > 5:      # single scattering: the in-scattered light at the hit too
                h = h + ((self.scatter._stored(p_hit) if self.mode == "pre" else v_iso), self.in_scatter(t_hit))
            C_1, alpha_1 = self._lit_segment(f, h, t_hit - t_f)
            C_2, alpha_2 = self._lit_segment(h, b, t_b - t_hit)
            _, c_iso = self._tf(v_iso)
            C_s = opacity * (c_iso * Ls_c + Ls_w)
            C = C_1 + (1.0 - alpha_1) * (C_s + (1.0 - opacity) * C_2)
            alpha = 1.0 - (1.0 - alpha_1) * (1.0 - opacity) * (1.0 - alpha_2)
        return C, alpha

    def parts(self, s_f, s_b, dt=None):
        """(C_f, C_b, A_f, A_b, alpha): the segment's emission weighted towards its front and
        its back, of the TF's colour and of white (C_f + C_b = C, A_f + A_b = the white
        emission).  post and pre shade at the front sample (per-sample shading)."""
        mode = self.mode
        length = self.d if dt is None else dt
        zero = mi.Color3f(0.0)
        if mode == "post":
            kappa, c = self._tf(s_f)
            alpha = 1.0 - dr.exp(-kappa * length)
            return c * alpha, zero, mi.Color3f(alpha), zero, alpha
        if mode == "pre":
            C, alpha = self._segment(s_f, s_b, dt)
            return C, zero, mi.Color3f(alpha), zero, alpha
        if mode == "preint":
            v = self._table2d(s_f, s_b)
            C, alpha = mi.Color3f(v[0], v[1], v[2]), v[3]
            w = self.back_tex.eval(mi.Point2f(tables.coord(s_b, self.n), tables.coord(s_f, self.n)))
            C_b, A_b = mi.Color3f(w[0], w[1], w[2]), mi.Color3f(w[3])
            if self.n <= EXACT_DIAGONAL_MAX_N:     # as in segment(); split evenly (thin limit)
                near = dr.abs(s_b - s_f) < 1.0 / (self.n - 1)
                C_n, alpha_n = self._near_diagonal(s_f, s_b)
                C, alpha = dr.select(near, C_n, C), dr.select(near, alpha_n, alpha)
                C_b, A_b = dr.select(near, 0.5 * C, C_b), dr.select(near, mi.Color3f(0.5 * alpha), A_b)
            A = mi.Color3f(alpha)
        else:
            ds = s_b - s_f
            near = dr.abs(ds) < 1.0 / (self.n - 1)
            inv_ds = dr.rcp(dr.select(near, 1.0, ds))
            u_f, u_b = self._u(s_f), self._u(s_b)
            F_f, F_b = self.int_tex.eval(u_f), self.int_tex.eval(u_b)
            M_f, M_b = self.moment_tex.eval(u_f), self.moment_tex.eval(u_b)
            mean = [(b - f) * inv_ds for f, b in zip(F_f, F_b)]
            # the mean of u f over the segment, u = (s - s_f) / (s_b - s_f): half the mean
            # where the two are less than a bin apart (the limit), clipped to [0, mean]
            back = [dr.clip(((mb - mf) - s_f * (b - f)) * inv_ds * inv_ds, dr.minimum(q, 0.0), dr.maximum(q, 0.0))
                    for f, b, mf, mb, q in zip(F_f, F_b, M_f, M_b, mean)]
            kappa_m, c_m = self._tf(0.5 * (s_f + s_b), near)      # the limit, only where taken
            if mode == "preint_nosa":
                lim = [kappa_m] + [kappa_m * c_m[k] for k in range(3)]
                q = [dr.select(near, lim[k], mean[k]) * length for k in range(4)]
                qb = [dr.select(near, 0.5 * lim[k], back[k]) * length for k in range(4)]
                alpha = 1.0 - dr.exp(-q[0])
                C, C_b = mi.Color3f(q[1], q[2], q[3]), mi.Color3f(qb[1], qb[2], qb[3])
                A, A_b = mi.Color3f(q[0]), mi.Color3f(qb[0])
                return C - C_b, C_b, A - A_b, A_b, alpha
            alpha_m = 1.0 - dr.exp(-kappa_m * self.d)
            lim = [alpha_m] + [c_m[k] * alpha_m for k in range(3)]
            q = [dr.select(near, lim[k], mean[k]) for k in range(4)]
            qb = [dr.select(near, 0.5 * lim[k], back[k]) for k in range(4)]
            alpha, C, C_b, A_b = q[0], mi.Color3f(q[1], q[2], q[3]), mi.Color3f(qb[1], qb[2], qb[3]), mi.Color3f(qb[0])
            A = mi.Color3f(alpha)
        if dt is not None:                        # the tables' rescaling, applied to every part
            _, alpha_r = self._rescale(C, alpha, dt)
            a = _unit(alpha)
            f = dr.select(a > 1e-6, alpha_r / dr.maximum(a, 1e-6), dt / self.d)
            C, C_b, A, A_b, alpha = C * f, C_b * f, A * f, A_b * f, alpha_r
        return C - C_b, C_b, A - A_b, A_b, alpha

    def _segment(self, s_f, s_b, dt=None):
        mode = self.mode
        length = self.d if dt is None else dt
        if mode == "post":
            kappa, c = self._tf(s_f)
            alpha = 1.0 - dr.exp(-kappa * length)
            return c * alpha, alpha

        if mode == "pre":
            kappa, kc = s_f.x, mi.Color3f(s_f.y, s_f.z, s_f.w)
            alpha = 1.0 - dr.exp(-kappa * length)
            return kc * dr.select(kappa > 0.0, alpha / dr.maximum(kappa, 1e-30), length), alpha

        if mode == "preint":
            v = self._table2d(s_f, s_b)
            C, alpha = mi.Color3f(v[0], v[1], v[2]), v[3]
            # Within one bin of the diagonal the bilinear lookup mixes the diagonal's
            # homogeneous entries with whole-ramp ones (alpha 17-43 % off at N <= 4 on TFs
            # that N entries hold exactly): small tables integrate such segments from the
            # 1-D TF directly.  From N = 64 on that error is second order and invisible (CT
            # head, comb TF, steps 0.25-2: the same image error at N = 256 and 1024 with
            # and without), while the extra lookups cost 30-40 % of a frame.
            if self.n <= EXACT_DIAGONAL_MAX_N:
                near = dr.abs(s_b - s_f) < 1.0 / (self.n - 1)
                C_n, alpha_n = self._near_diagonal(s_f, s_b)
                C, alpha = dr.select(near, C_n, C), dr.select(near, alpha_n, alpha)
            return self._rescale(C, alpha, dt)

        # Integral-function modes: (F(s_b) - F(s_f)) / (s_b - s_f), or its limit at
        # s_mean when the two are less than one table bin apart.
        ds = s_b - s_f
        near = dr.abs(ds) < 1.0 / (self.n - 1)
        inv_ds = dr.rcp(dr.select(near, 1.0, ds))
        F_f, F_b = self.int_tex.eval(self._u(s_f)), self.int_tex.eval(self._u(s_b))
        q = [(b - f) * inv_ds for f, b in zip(F_f, F_b)]
        kappa_m, c_m = self._tf(0.5 * (s_f + s_b), near)          # the limit, only where taken

        if mode == "preint_nosa":
            kappa_mean = dr.select(near, kappa_m, q[0])
            kc_mean = dr.select(near, kappa_m * c_m, mi.Color3f(q[1], q[2], q[3]))
            alpha = 1.0 - dr.exp(-kappa_mean * length)
            return kc_mean * length, alpha

        # preint_1d: arithmetic means of 1 - exp(-kappa d) (= 1 - mean transparency) and
        # of c (1 - exp(-kappa d))
        alpha_m = 1.0 - dr.exp(-kappa_m * self.d)
        alpha = dr.select(near, alpha_m, q[0])
        C = dr.select(near, c_m * alpha_m, mi.Color3f(q[1], q[2], q[3]))
        return self._rescale(C, alpha, dt)

    def _near_diagonal(self, s_f, s_b):
        """(C, alpha) of a whole segment less than one bin long in s.  The N-entry
        kappa is linear on each side of the one entry s_j that can lie between s_f and s_b,
        so the segment splits there (or at its middle) into two pieces, each exact in alpha
        by its midpoint value; their colours composite front to back."""
        h = 1.0 / (self.n - 1)
        ds = s_b - s_f
        lo, hi = dr.minimum(s_f, s_b), dr.maximum(s_f, s_b)
        node = dr.ceil(lo * (self.n - 1)) * h
        m = dr.select((node > lo) & (node < hi), node, 0.5 * (lo + hi))
        w_f = dr.select(dr.abs(ds) > 0.0, dr.abs(m - s_f) / dr.maximum(dr.abs(ds), 1e-30), 0.5)
        k_f, c_f = self._tf(0.5 * (s_f + m))
        k_b, c_b = self._tf(0.5 * (m + s_b))
        alpha_f = 1.0 - dr.exp(-k_f * self.d * w_f)
        alpha_b = 1.0 - dr.exp(-k_b * self.d * (1.0 - w_f))
        C = c_f * alpha_f + (1.0 - alpha_f) * (c_b * alpha_b)
        return C, 1.0 - (1.0 - alpha_f) * (1.0 - alpha_b)

    def _table2d(self, s_f, s_b):
        """Bilinear lookup of table[i_front, i_back] (entries at j / (N - 1), clamped)."""
        if self.pairs is None:   # texture (x, y) = (s_b, s_f)
            return self.tex2.eval(mi.Point2f(tables.coord(s_b, self.n), tables.coord(s_f, self.n)))
        n = self.n
        x, y = dr.clip(s_b, 0.0, 1.0) * (n - 1), dr.clip(s_f, 0.0, 1.0) * (n - 1)
        x0, y0 = dr.minimum(dr.floor(x), n - 2), dr.minimum(dr.floor(y), n - 2)
        fx, fy = x - x0, y - y0
        j = mi.UInt32(dr.fma(y0, n, x0))
        lo = dr.gather(mi.ArrayXf, self.pairs, j, shape=(8, dr.width(j)))        # row y0: x0, x0 + 1
        hi = dr.gather(mi.ArrayXf, self.pairs, j + n, shape=(8, dr.width(j)))    # row y0 + 1
        return [dr.lerp(dr.lerp(lo[k], lo[k + 4], fx), dr.lerp(hi[k], hi[k + 4], fx), fy) for k in range(4)]

    def _rescale(self, C, alpha, dt):
        """Table entries are for length d; rescale for a segment of length dt."""
        if dt is None:
            return C, alpha
        alpha = _unit(alpha)
        return self._scaled(C, alpha, 1.0 - alpha, dt / self.d)

    @staticmethod
    def _scaled(C, alpha, T, r):
        """(C, alpha) of length d (T = 1 - alpha) at r times that length."""
        alpha_r = 1.0 - dr.power(T, r)
        return C * dr.select(alpha > 1e-6, alpha_r / dr.maximum(alpha, 1e-6), r), alpha_r
