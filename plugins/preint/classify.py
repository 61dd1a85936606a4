"""The classification modes: one class each, one registry (``MODES``).

A classifier answers, for the march:

* ``fetch(wf, p, t)``: what is stored per sample point ``p`` (unit-cube coordinates) --
  the scalar s, or for pre-classification the interpolated (kappa, kappa c); in a lit
  wavefront ``wf`` a ``shading.LitSample`` with the lighting there;
* ``segment(f, b, dt, wf)``: (C, alpha) of the segment of length dt (default: a whole
  one, d) between the front sample ``f`` and the back sample ``b`` (full pre-integration
  after Engel, Kraus & Ertl 2001, integral functions after Lum, Wilson & Ma 2004);
* ``piece(cubic, dt, K)``: (C, alpha) of a cell piece whose value is a cubic in the ray
  parameter (``segments="cubic"``), as K linear parts.

Compositing does not care which mode produced (C, alpha).  Table modes are built
for the render's step ``d``; a shorter last segment dt uses
``alpha' = 1 - (1 - alpha)^(dt/d)`` and ``C' = C alpha' / alpha``.

A mode is a subclass of :class:`Classifier` with its ``name`` in ``MODES``: it builds its
tables (``build``) and says what a sample stores (``stored``), what a segment gives
(``_segment``) and its front- and back-weighted parts for lighting (``parts``).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from . import exact as exact_tf, exact_piece, iso as isosurfaces, tables
from .scattering import ScatterSample
from .shading import LitSample
from .tfeval import TableTF, texture1d

#: Largest full 2-D table whose near-diagonal segments are integrated exactly (see segment)
EXACT_DIAGONAL_MAX_N = 16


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


class Classifier:
    """What every mode shares: the N-entry TF (every mode reads it: post's lookups, the
    limits, skipping's bins), the per-sample records, rescaling, cubic pieces."""
    name = None
    #: what the automatic table size is chosen for: the N-entry 1-D tables ("tf") or
    #: the full 2-D table ("full2d", N^2 entries)
    table_kind = "tf"
    #: the voxels are classified before interpolation (the classifier depends on the data)
    classifies_voxels = False
    #: the tables hold segments of length d: shorter ones are rescaled
    tables_for_d = False
    #: exact TF: (C, alpha) of a part on which kappa and c are linear (exact.py); a cell
    #: piece is then cut at its cubic's control-point crossings (tfeval.ExactTF).  None: K
    #: equal parts.
    linear_part = None
    #: ... and of a part of a cubic piece, given its exact profile (exact_piece.Curve); None: linear
    curved_part = None

    def __init__(self, medium, n, d, max_table_bytes=tables.DEFAULT_MAX_TABLE_BYTES, lit=False,
                 iso=None, scatter=False, tf=None, ad=None, cubic=False, tf_eval=TableTF):
        """``lit``: the back-weighted tables exist (lighting, isosurfaces, scattering).
        ``iso``: a ``settings.Iso`` or None.  ``scatter``: single scattering's twin on the TF
        with the albedo as its colour, lit by the in-scattered light (an emission of colour
        albedo kappa, interpolated along the segment like the lighting).  ``cubic``: pieces
        of the exact cubic s(t) are asked for (``piece``).  ``ad``: an
        ``adjoint.DiffTables`` for a derivative pass: the tables (and pre's classified
        volume) are then its leaves, read through textures (differentiable).  ``tf_eval``:
        how the TF is evaluated (``tfeval.TF_EVALS``): "exact" integrates it as the
        piecewise-linear function it is (``exact.py``), no N-entry table, N then only the
        resolution of skipping's bins; "table" through the N-entry tables (the class)."""
        self.n, self.d = int(n), float(d)
        self.medium = medium
        self.lit = lit or scatter
        self.iso = iso
        self.scatter = type(self)(medium, n, d, max_table_bytes, lit=True, tf=medium.tf.albedo_tf(),
                                  tf_eval=tf_eval) if scatter else None
        tf = tf or medium.tf
        self.table = ad.table if ad is not None else tables.get_table
        self.refetch = ad is not None and (self.classifies_voxels or "data" in ad.wrt)
        #: a derivative pass's field of the data leaf (``field``), or None
        self.ad_field = ad.field if ad is not None else None
        #: the 1-D modes' means take their derivative in s in closed form (_linearised_means)
        self.linearised = ad is not None and "data" in ad.wrt
        #: the TF's evaluation (tfeval.py): what _tf reads and which form a segment takes
        self.tf_eval = tf_eval(self, tf, ad, max_table_bytes, cubic)
        self.tf_eval.prepare(self, tf, ad, max_table_bytes, cubic)

    @property
    def field(self):
        """The scalar field the march reads: a derivative pass's data leaf, else the
        medium's own (looked up each time: a new ``data`` gives the medium a new field)."""
        return self.ad_field if self.ad_field is not None else self.medium.field

    def build(self, tf, max_table_bytes, ad, cubic):
        """The mode's own tables (none: post reads the TF)."""

    def build_exact(self, tf, ad):
        """What the mode needs beside the control points when exact (nothing but pre's
        classified voxels)."""

    # -- per sample ----------------------------------------------------------
    def fetch(self, wf, p, t=None):
        """What a sample stores at unit-cube point p (ray parameter t); in a wavefront with
        a shader (lighting, isosurfaces, scattering) the record with the lighting factors
        there (``wf.ambient`` and 0 when the volume is not lit)."""
        if wf.shader is None:
            return self.stored(p)
        s, g = wf.shader.fetch(p)
        if wf.volume_lit:
            L_c, L_w = wf.shader.light(t, g)
        else:
            L_c, L_w = mi.Color3f(wf.ambient), mi.Color3f(0.0)
        if wf.in_scatter is None:
            return LitSample(self.value_at(p, s), L_c, L_w, mi.Float(t), s)
        return ScatterSample(self.value_at(p, s), L_c, L_w, mi.Float(t), s, self.scatter.value_at(p, s),
                             wf.in_scatter(t))

    def again(self, value, p):
        """A sample's value for a derivative pass's recomputation: fetched afresh at p when
        it depends on what is differentiated (pre's classified volume, the voxels)."""
        return self.stored(p) if self.refetch else value

    def stored(self, p):
        """What a sample stores at p: the scalar."""
        return self.field.eval(p)

    def value_at(self, p, s):
        """What a sample stores at p, where the scalar s is known."""
        return s

    def corners(self, p, active=True):
        """The stored values of the 8 voxels of the cell around p (bit 0 of a corner's
        index is x, bit 1 y, bit 2 z): what one trilinear lookup reads."""
        return self.field.eval_fetch(p, active)

    def _u(self, s):
        return mi.Point1f(tables.coord(s, self.n))

    def _tf(self, s, active=True):
        """(kappa, c) at s: of the N-entry TF, or of the TF itself when exact (zero where not
        ``active``)."""
        return self.tf_eval(s, active)

    @property
    def positive_bins(self):
        """Per bin of s: is kappa above zero anywhere on it (``tfeval``)?  Empty-space
        skipping, with the bins that hold an iso value."""
        positive = self.tf_eval.positive_bins()
        if self.iso is not None:   # a cell whose range holds an iso value holds a surface
            edges = np.linspace(0.0, 1.0, len(positive) + 1)
            for v in self.iso.values:
                positive |= (edges[:-1] <= v) & (v <= edges[1:])
        return positive

    # -- per segment ---------------------------------------------------------
    def segment(self, s_f, s_b, dt=None, wf=None):
        """(C, alpha) of a segment of length dt, or of a whole one (length d) by default:
        then the tables are read as they are, without rescaling.  Lit samples
        (``LitSample``, from a lit wavefront ``wf``) shade it (``lit_segment``), and cross
        isosurfaces (``iso.py``) when the render has them."""
        if isinstance(s_f, LitSample):
            if self.iso is not None:
                return isosurfaces.segment(self, wf, s_f, s_b, dt)
            return self.lit_segment(wf, s_f, s_b, dt)
        return self.tf_eval.segment(self, s_f, s_b, dt)

    def parts(self, s_f, s_b, dt=None):
        """(C_f, C_b, A_f, A_b, alpha): the segment's front- and back-weighted parts of the
        TF's colour and of white, for lighting."""
        return self.tf_eval.parts(self, s_f, s_b, dt)

    def piece(self, cubic, dt, K, j=None):
        """(C, alpha) of a cell piece of length dt whose stored value is the cubic sum_k p_k u^k
        (u in [0, 1], ``segments="cubic"``); ``j``: its TF interval found by the cut, or None."""
        return self.tf_eval.piece(self, cubic, dt, K, j)

    def piece_cut(self, K):
        """None, or where the march cuts a cell piece (``ExactTF.piece_cut``)."""
        return self.tf_eval.piece_cut(self, K)

    def _exact_segment(self, ltf, s_f, s_b, dt):
        """A segment with the exact TF: by default the mode's own (post and pre read the TF
        at their samples, which ``_tf`` gives exactly)."""
        return self._segment(s_f, s_b, dt)

    def _exact_parts(self, ltf, s_f, s_b, dt):
        return self._parts(s_f, s_b, dt)

    def lit_segment(self, wf, f, b, dt):
        """C = L_c,f C_f + L_c,b C_b + L_w,f A_f + L_w,b A_b: the segment's emission split
        into its front- and back-weighted parts (weights 1 - u and u along it) of the TF's
        colour (C) and of white (A): interpolated pre-integrated lighting."""
        C_f, C_b, A_f, A_b, alpha = self.parts(f.v, b.v, dt)
        C = f.L_c * C_f + b.L_c * C_b + f.L_w * A_f + b.L_w * A_b if wf.emission else mi.Color3f(0.0)
        if isinstance(f, ScatterSample):    # albedo-coloured emission lit by the in-scattered light
            S_f, S_b, _, _, _ = self.scatter.parts(f.v_scatter, b.v_scatter, dt)
            C += f.S * S_f + b.S * S_b
        return C, alpha

    def _piece(self, cubic, dt, K):
        """A cubic piece pre-integrated as K linear parts between its values at u = j / K and
        composited front to back.  The table modes' parts are read for length d and the piece
        rescaled once (its parts share one length); the others take the length exactly."""
        p0, p1, p2, p3 = cubic
        value = lambda j: ((p3 * (j / K) + p2) * (j / K) + p1) * (j / K) + p0
        C, T = mi.Color3f(0.0), mi.Float(1.0)
        length = dt / K
        rescale = self.tables_for_d
        v_f = p0
        for j in range(1, K + 1):
            v_b = value(j)
            C_j, alpha_j = self._segment(v_f, v_b, None if rescale else length)
            C += T * C_j
            T *= 1.0 - alpha_j
            v_f = v_b
        return self._scaled(C, 1.0 - T, T, length / self.d) if rescale else (C, 1.0 - T)

    def _rescaled_parts(self, C, C_b, A, A_b, alpha, dt):
        """(C_f, C_b, A_f, A_b, alpha) of the table modes: the tables' rescaling to dt,
        applied to every part."""
        if dt is not None:
            _, alpha_r = self._rescale(C, alpha, dt)
            a = _unit(alpha)
            f = dr.select(a > 1e-6, alpha_r / dr.maximum(a, 1e-6), dt / self.d)
            C, C_b, A, A_b, alpha = C * f, C_b * f, A * f, A_b * f, alpha_r
        return C - C_b, C_b, A - A_b, A_b, alpha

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


class Post(Classifier):
    """Post-classification: the TF at the front sample, over the segment's length."""
    name = "post"

    def _segment(self, s_f, s_b, dt=None):
        kappa, c = self._tf(s_f)
        alpha = 1.0 - dr.exp(-kappa * (self.d if dt is None else dt))
        return c * alpha, alpha

    def _parts(self, s_f, s_b, dt=None):
        """Per-sample shading: everything at the front."""
        C, alpha = self._segment(s_f, s_b, dt)
        zero = mi.Color3f(0.0)
        return C, zero, mi.Color3f(alpha), zero, alpha


class Pre(Classifier):
    """Pre-classification: the voxels classified through the TF first, (kappa, kappa c)
    interpolated, taken at the front sample."""
    name = "pre"
    classifies_voxels = True

    def build(self, tf, max_table_bytes, ad, cubic):
        # Classify the voxels first (through the same N-entry TF), then interpolate;
        # in Dr.Jit (every core): a TF edit reclassifies the whole volume
        # one lane per output float, written in place, interleaved (kappa, kappa c): a
        # 512^3 volume in ~1.8 s, where four strided scatters took ~4.5 s (measured)
        medium = self.medium
        medium.check_derived("classification pre", 16)
        field = self.field
        nz, ny, nx = field.local_shape
        j = dr.arange(mi.UInt32, 4 * nx * ny * nz)
        ch = j & 3
        with dr.suspend_grad():       # a derivative pass chains it itself (adjoint.Classified)
            leaf = ad.data() if ad is not None else None
            s = field.gather(j >> 2) if leaf is None else dr.gather(mi.Float, leaf, j >> 2)
            kappa, c = self._tf(s)     # the N-entry TF every mode reads
            vox = kappa * dr.select(ch == 0, 1.0, dr.select(ch == 1, c.x, dr.select(ch == 2, c.y, c.z)))
        if ad is not None:
            vox = ad.classified(vox)
        self.vol_tex = mi.Texture3f(mi.TensorXf(vox, shape=(nz, ny, nx, 4)), filter_mode=dr.FilterMode.Linear,
                                    wrap_mode=dr.WrapMode.Clamp)

    def build_exact(self, tf, ad):
        self.build(tf, None, ad, False)        # the voxels through the exact TF

    def stored(self, p):
        v = self.vol_tex.eval(self.field.local(p))
        return mi.Vector4f(v[0], v[1], v[2], v[3])

    def value_at(self, p, s):
        return self.stored(p)

    def corners(self, p, active=True):
        return [mi.Vector4f(v[0], v[1], v[2], v[3]) for v in self.vol_tex.eval_fetch(self.field.local(p), active)]

    def _segment(self, s_f, s_b, dt=None):
        length = self.d if dt is None else dt
        kappa, kc = s_f.x, mi.Color3f(s_f.y, s_f.z, s_f.w)
        alpha = 1.0 - dr.exp(-kappa * length)
        return kc * dr.select(kappa > 0.0, alpha / dr.maximum(kappa, 1e-30), length), alpha

    _parts = Post._parts


class Preint(Classifier):
    """Full pre-integration: the 2-D table of whole segments (with self-attenuation)."""
    name = "preint"
    table_kind = "full2d"
    tables_for_d = True
    linear_part = staticmethod(exact_tf.full_part)
    curved_part = staticmethod(exact_piece.full_curved_part)

    def build(self, tf, max_table_bytes, ad, cubic):
        n, d = self.n, self.d
        if self.lit:   # [C, alpha] and the back-weighted [C_b, A_b] of one build (lighting)
            t8 = tables.get_table("full2d_back", tf, n, d, 2 * max_table_bytes)
            t = np.ascontiguousarray(t8[..., :4])
            self.back_tex = mi.Texture2f(mi.TensorXf(np.ascontiguousarray(t8[..., 4:])),
                                         filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        else:
            t = self.table("full2d", tf, n, d, max_table_bytes)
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

    def _exact_segment(self, ltf, s_f, s_b, dt):
        return exact_tf.full(ltf, s_f, s_b, self.d if dt is None else dt)

    def _exact_parts(self, ltf, s_f, s_b, dt):
        return exact_tf.full_parts(ltf, s_f, s_b, self.d if dt is None else dt)

    def _segment(self, s_f, s_b, dt=None):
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

    def _parts(self, s_f, s_b, dt=None):
        """The back-weighted table [C_b, A_b] beside the table; near the diagonal of a small
        table split evenly (the thin limit), as in _segment."""
        v = self._table2d(s_f, s_b)
        C, alpha = mi.Color3f(v[0], v[1], v[2]), v[3]
        w = self.back_tex.eval(mi.Point2f(tables.coord(s_b, self.n), tables.coord(s_f, self.n)))
        C_b, A_b = mi.Color3f(w[0], w[1], w[2]), mi.Color3f(w[3])
        if self.n <= EXACT_DIAGONAL_MAX_N:
            near = dr.abs(s_b - s_f) < 1.0 / (self.n - 1)
            C_n, alpha_n = self._near_diagonal(s_f, s_b)
            C, alpha = dr.select(near, C_n, C), dr.select(near, alpha_n, alpha)
            C_b, A_b = dr.select(near, 0.5 * C, C_b), dr.select(near, mi.Color3f(0.5 * alpha), A_b)
        return self._rescaled_parts(C, C_b, mi.Color3f(alpha), A_b, alpha, dt)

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


class IntegralFunctions(Classifier):
    """The 1-D modes: a segment's mean of an integrand is (F(s_b) - F(s_f)) / (s_b - s_f),
    or its limit at the mean s when the two are less than one table bin apart."""
    #: the table kind of the integral functions (its ``_piece`` and ``_moment`` kinds too)
    int_kind = None

    def build(self, tf, max_table_bytes, ad, cubic):
        n, d = self.n, (self.d if self.tables_for_d else None)
        self.int_tex = texture1d(self.table(self.int_kind, tf, n, d))
        # cubic cell pieces: the integral function and its integrand in one lookup
        # (entry j with entry j + 1 in one record of 16 floats: a lookup is one packet
        # gather, not a gather per channel and neighbour)
        self.piece_pairs = neighbour_pairs(tables.get_table(self.int_kind + "_piece", tf, n, d)) \
            if cubic and ad is None else None      # (a derivative pass reads the leaves)
        # lighting: the back-weighted moments of the integral functions (shading.py)
        if self.lit:
            self.moment_tex = texture1d(tables.get_table(self.int_kind + "_moment", tf, n, d))

    def _means(self, s_f, s_b):
        """(near, inv_ds, F_f, F_b, the means q, (kappa, c) at the mean s where near)."""
        ds = s_b - s_f
        near = dr.abs(ds) < 1.0 / (self.n - 1)
        inv_ds = dr.rcp(dr.select(near, 1.0, ds))
        u_f, u_b = self._u(s_f), self._u(s_b)
        if self.linearised:
            return (near, inv_ds, (u_f, u_b), None, None, self._linearised_means(s_f, s_b, inv_ds)) + \
                self._tf(0.5 * (s_f + s_b), near)
        F_f, F_b = self.int_tex.eval(u_f), self.int_tex.eval(u_b)
        q = [(b - f) * inv_ds for f, b in zip(F_f, F_b)]
        kappa_m, c_m = self._tf(0.5 * (s_f + s_b), near)          # the limit, only where taken
        return near, inv_ds, (u_f, u_b), F_f, F_b, q, kappa_m, c_m

    def _linearised_means(self, s_f, s_b, inv_ds):
        """The means q for a derivative pass with respect to the voxels: the same values, with
        their derivatives in s given once, dq/ds_b = (f(s_b) - q) / ds and dq/ds_f =
        (q - f(s_f)) / ds (f: the slope of F's bin), instead of through the quotient, whose
        derivative cancels two terms of O(f / ds): forward and reverse mode summed those
        cancellations differently (1e-5 apart a voxel, measured) and now share one number."""
        s_f0, s_b0, inv0 = dr.detach(s_f), dr.detach(s_b), dr.detach(inv_ds)
        u_f, u_b = self._u(s_f0), self._u(s_b0)
        F_f, F_b = self.int_tex.eval(u_f), self.int_tex.eval(u_b)        # their links to the tables stay
        q = [(b - f) * inv0 for f, b in zip(F_f, F_b)]
        with dr.suspend_grad():
            (lo_f, hi_f), (lo_b, hi_b) = self.int_tex.eval_fetch(u_f), self.int_tex.eval_fetch(u_b)
        out = []
        for k in range(4):
            q0 = dr.detach(q[k])
            a_b = (dr.detach(hi_b[k] - lo_b[k]) * (self.n - 1) - q0) * inv0
            a_f = (q0 - dr.detach(hi_f[k] - lo_f[k]) * (self.n - 1)) * inv0
            out.append(q[k] + a_b * (s_b - s_b0) + a_f * (s_f - s_f0))      # + 0 in value: the same bits
        return out

    #: exact.py's closed-form means over a linear part of the TF (exact mode)
    exact_means = None

    def _exact_segment(self, ltf, s_f, s_b, dt):
        q, _ = type(self).exact_means(ltf, s_f, s_b, self.d if dt is None else dt)
        return self._from_means(mi.Bool(False), q, 0.0, 0.0, self._exact_dt(dt))

    def _exact_parts(self, ltf, s_f, s_b, dt):
        """The folded means and moments of exact.py."""
        mean, back = type(self).exact_means(ltf, s_f, s_b, self.d if dt is None else dt)
        return self._parts_from_means(mi.Bool(False), mean, back, 0.0, mi.Color3f(0.0), self._exact_dt(dt))

    def _segment(self, s_f, s_b, dt=None):
        near, _, _, _, _, q, kappa_m, c_m = self._means(s_f, s_b)
        return self._from_means(near, q, kappa_m, c_m, dt)

    def _parts(self, s_f, s_b, dt=None):
        """The means and the back-weighted means (the moments M of u f, u = (s - s_f) /
        (s_b - s_f)): half the mean where the two are less than a bin apart (the limit),
        clipped to [0, mean]."""
        near, inv_ds, (u_f, u_b), F_f, F_b, mean, kappa_m, c_m = self._means(s_f, s_b)
        M_f, M_b = self.moment_tex.eval(u_f), self.moment_tex.eval(u_b)
        back = [dr.clip(((mb - mf) - s_f * (b - f)) * inv_ds * inv_ds, dr.minimum(q, 0.0), dr.maximum(q, 0.0))
                for f, b, mf, mb, q in zip(F_f, F_b, M_f, M_b, mean)]
        return self._parts_from_means(near, mean, back, kappa_m, c_m, dt)

    def _piece(self, cubic, dt, K):
        """As Classifier._piece, reading F and its integrand once per point (K + 1 lookups,
        not 3 K: a part's back is the next one's front); a part less than a bin long in s
        takes the mean of the integrand at its ends (f is linear there)."""
        if self.piece_pairs is None:
            return Classifier._piece(self, cubic, dt, K)
        p0, p1, p2, p3 = cubic
        value = lambda j: ((p3 * (j / K) + p2) * (j / K) + p1) * (j / K) + p0
        C, T = mi.Color3f(0.0), mi.Float(1.0)
        length = dt / K
        v_f = p0
        F_f = self._piece_lookup(v_f)
        for j in range(1, K + 1):
            v_b = value(j)
            F_b = self._piece_lookup(v_b)
            ds = v_b - v_f
            near = dr.abs(ds) < 1.0 / (self.n - 1)
            inv_ds = dr.rcp(dr.select(near, 1.0, ds))
            q = [dr.select(near, 0.5 * (F_f[4 + k] + F_b[4 + k]), (F_b[k] - F_f[k]) * inv_ds) for k in range(4)]
            C, alpha_j = self._add_part(C, T, q, length)
            T *= 1.0 - alpha_j
            v_f, F_f = v_b, F_b
        # (1 - alpha)^r of the piece is the product of its parts' (1 - alpha_j)^r
        return self._scaled(C, 1.0 - T, T, length / self.d) if self.tables_for_d else (C, 1.0 - T)

    def _piece_lookup(self, s):
        """[F, f] at s, linear between entries (clamped), from the records of ``piece``."""
        n = self.n
        x = dr.clip(s, 0.0, 1.0) * (n - 1)
        j = dr.minimum(dr.floor(x), n - 2)
        u = x - j
        r = dr.gather(mi.ArrayXf, self.piece_pairs, mi.UInt32(j), shape=(16, dr.width(x)))
        return [dr.lerp(r[k], r[k + 8], u) for k in range(8)]


class PreintNosa(IntegralFunctions):
    """Integral functions of kappa and kappa c, no self-attenuation: exact in the length."""
    name = "preint_nosa"
    int_kind = "nosa"
    exact_means = staticmethod(exact_tf.nosa_means)
    linear_part = staticmethod(exact_tf.nosa_part)

    def _exact_dt(self, dt):
        """The length the means are multiplied by (they are of kappa and kappa c)."""
        return self.d if dt is None else dt

    def _from_means(self, near, q, kappa_m, c_m, dt):
        length = self.d if dt is None else dt
        kappa_mean = dr.select(near, kappa_m, q[0])
        kc_mean = dr.select(near, kappa_m * c_m, mi.Color3f(q[1], q[2], q[3]))
        alpha = 1.0 - dr.exp(-kappa_mean * length)
        return kc_mean * length, alpha

    def _parts_from_means(self, near, mean, back, kappa_m, c_m, dt):
        length = self.d if dt is None else dt
        lim = [kappa_m] + [kappa_m * c_m[k] for k in range(3)]
        q = [dr.select(near, lim[k], mean[k]) * length for k in range(4)]
        qb = [dr.select(near, 0.5 * lim[k], back[k]) * length for k in range(4)]
        alpha = 1.0 - dr.exp(-q[0])
        C, C_b = mi.Color3f(q[1], q[2], q[3]), mi.Color3f(qb[1], qb[2], qb[3])
        A, A_b = mi.Color3f(q[0]), mi.Color3f(qb[0])
        return C - C_b, C_b, A - A_b, A_b, alpha

    @staticmethod
    def _add_part(C, T, q, length):
        return C + T * mi.Color3f(q[1], q[2], q[3]) * length, 1.0 - dr.exp(-q[0] * length)


class Preint1D(IntegralFunctions):
    """The 1-D arithmetic-mean table: the means of 1 - exp(-kappa d) (= 1 - mean
    transparency) and of c (1 - exp(-kappa d)) over the segment's s range."""
    name = "preint_1d"
    int_kind = "mean1d"
    tables_for_d = True
    exact_means = staticmethod(exact_tf.mean1d_means)
    linear_part = staticmethod(exact_tf.mean1d_part)

    @staticmethod
    def _exact_dt(dt):
        """None: exact means are for the segment's own length already (no rescaling)."""
        return None

    def _from_means(self, near, q, kappa_m, c_m, dt):
        alpha_m = 1.0 - dr.exp(-kappa_m * self.d)
        alpha = dr.select(near, alpha_m, q[0])
        C = dr.select(near, c_m * alpha_m, mi.Color3f(q[1], q[2], q[3]))
        return self._rescale(C, alpha, dt)

    def _parts_from_means(self, near, mean, back, kappa_m, c_m, dt):
        alpha_m = 1.0 - dr.exp(-kappa_m * self.d)
        lim = [alpha_m] + [c_m[k] * alpha_m for k in range(3)]
        q = [dr.select(near, lim[k], mean[k]) for k in range(4)]
        qb = [dr.select(near, 0.5 * lim[k], back[k]) for k in range(4)]
        alpha, C, C_b, A_b = q[0], mi.Color3f(q[1], q[2], q[3]), mi.Color3f(qb[1], qb[2], qb[3]), mi.Color3f(qb[0])
        return self._rescaled_parts(C, C_b, mi.Color3f(alpha), A_b, alpha, dt)

    @staticmethod
    def _add_part(C, T, q, length):
        return C + T * mi.Color3f(q[1], q[2], q[3]), _unit(q[0])


#: The registry: a classification's name -> its class.  A new mode is a subclass of
#: Classifier (or IntegralFunctions) with a ``name``, listed here.
MODES = {cls.name: cls for cls in (Post, Pre, Preint, PreintNosa, Preint1D)}
