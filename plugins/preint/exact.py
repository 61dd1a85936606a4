"""Exact integration of a piecewise-linear TF (design section 6): no table of the TF.

A TF given by control points p_k is linear in s between them.  A segment on which s is
linear in t (from s_f to s_b over a length D) is cut at the control points it crosses,
t_k = D (p_k - s_f) / (s_b - s_f); on each part kappa and c are linear in the part's
parameter u, and with tau_f = kappa_f D_i, tau_b = kappa_b D_i

    zeta = exp(-(tau_f + tau_b) / 2),   alpha = 1 - zeta,
    C    = c_f (1 - psi) + c_b (psi - zeta),   psi = int_0^1 exp(-tau_f u - (tau_b - tau_f) u^2 / 2) du

(Moreland & Angel 2004, partial pre-integration).  ``psi`` depends on the two optical depths
only, never on the TF, so one table serves every TF and a TF edit rebuilds nothing but the
control-point arrays.  A part uses the *front weight* R = (1 - psi) / alpha in [0, 1]
(C = alpha (c_b + R (c_f - c_b))) and, for lighting, the second moment M = int u^2 dA / alpha
(dA = Lambda' exp(-Lambda) du): one lookup of a TF-independent table (``weights.py``).

The 1-D modes use the same walk: the mean of their integrands over [s_f, s_b] is the
length-weighted sum of closed-form means over the linear parts.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from .exact_piece import CubicPieces
from .weights import full_part, one_minus_exp, part

#: Largest TF differentiated with the exact forms: a derivative pass unrolls the walk over
#: the parts (reverse-mode AD does not cross a symbolic loop), one part per control point.
MAX_GRAD_POINTS = 64
#: Bins of the skipping test: a bin is non-empty when kappa > 0 anywhere on it.
SKIP_BINS = 4096
#: Largest index from s to the control-point interval (uint32 entries, 256 KiB): with the
#: points at least two bins apart a lookup is two reads; closer points take a binary search.
MAX_INDEX_BINS = 1 << 16
#: Floats of an interval's record: kappa and c of its ends interleaved (8, one packet gather:
#: Dr.Jit 1.5 gathers a record of 2, 4 or 8 floats as one vector load a lane and a transpose,
#: one of 16 as a gather per float); its ends' positions are read from the points
RECORD = 8


def _gauss_legendre(n):
    """n-point Gauss-Legendre rule on [0, 1]: ((node, weight), ...) as Python floats."""
    x, w = np.polynomial.legendre.leggauss(n)
    return tuple((float(u), float(v)) for u, v in zip((x + 1) / 2, w / 2))


# -- closed-form means over a linear part (the 1-D modes) -----------------------------------
def _phi(k_f, k_b):
    """int_0^1 w^m e^{-k(w)} dw for m = 0, 1, 2, k linear from k_f to k_b; series in
    delta = k_b - k_f where the closed forms cancel."""
    delta = k_b - k_f
    e_f = dr.exp(-k_f)
    small = dr.abs(delta) < 0.35
    dd = dr.select(small, 1.0, delta)
    e_b = dr.exp(-k_b)
    p0 = (e_f - e_b) / dd
    p1 = (e_f - e_b * (1.0 + dd)) / (dd * dd)
    p2 = (2.0 * e_f - e_b * (dd * dd + 2.0 * dd + 2.0)) / (dd * dd * dd)
    # e^{-k_f} sum (-delta)^n / (n! (n + 1 + m)), m = 0, 1, 2
    s0 = 1.0 - delta * (1 / 2 - delta * (1 / 6 - delta * (1 / 24 - delta * (1 / 120 - delta * (1 / 720)))))
    s1 = 0.5 - delta * (1 / 3 - delta * (1 / 8 - delta * (1 / 30 - delta * (1 / 144 - delta * (1 / 840)))))
    s2 = 1 / 3 - delta * (1 / 4 - delta * (1 / 10 - delta * (1 / 36 - delta * (1 / 168 - delta * (1 / 960)))))
    return dr.select(small, e_f * s0, p0), dr.select(small, e_f * s1, p1), dr.select(small, e_f * s2, p2)


class LinearTF(CubicPieces):
    """The TF's control points on the device, and the walk over the linear parts of a
    segment.  ``kappa`` / ``color`` (Dr.Jit arrays) replace the TF's values when given:
    a derivative pass's leaves."""

    def __init__(self, tf, kappa=None, color=None, unrolled=False, s_range=None, branched=True):
        """``s_range``: (lo, hi) of the scalar the walks meet (the data's): with ``unrolled``
        (a derivative pass) a walk takes one step per control point strictly inside it, not
        per point of the TF; ``branched``: a derivative pass may walk a cell piece in a
        symbolic branch (not where the voxels are differentiated: ``_branch``)."""
        points = np.asarray(tf.points, np.float64)
        k, c = np.asarray(tf.extinction, np.float64), np.asarray(tf.color, np.float64)
        if len(points) == 1:      # a constant TF: one part everywhere
            points, k, c = np.array([0.0, 1.0]), np.repeat(k, 2), np.repeat(c, 2, axis=0)
            with dr.resume_grad():
                kappa = None if kappa is None else dr.gather(mi.Float, kappa, mi.UInt32([0, 0]))
                color = None if color is None else dr.gather(mi.Color3f, color, mi.UInt32([0, 0]))
        self.P = len(points)
        self.host = (points, k, c)
        self.X = mi.Float(points.astype(np.float32))
        self.kappa = kappa if kappa is not None else mi.Float(k.astype(np.float32))
        self.color = color if color is not None else mi.Color3f(*(c[:, i].astype(np.float32) for i in range(3)))
        self.unrolled, self.branched = unrolled, branched
        lo, hi = s_range if s_range is not None else (-1.0, 2.0)
        #: the control points a walk can cross (those strictly inside the scalar's range)
        self.crossable = int(np.count_nonzero((points > lo) & (points < hi)))
        dr.make_opaque(self.X)
        # s -> interval in O(1): bin m of M holds at most one point; first[m] is the interval of m / M
        gap = float(np.diff(points).min())
        M = 1 << int(np.ceil(np.log2(max(2.0 / gap, 1.0)))) if gap > 0 else MAX_INDEX_BINS * 2
        self.M = M if M <= MAX_INDEX_BINS else None
        # the counts enter the kernels as opaque values, not literals: a TF of another size
        # (an edit in the viewer, another preset) reuses the compiled kernel (it compiled anew,
        # seconds per TF)
        self._P = dr.opaque(mi.Int32, self.P)
        self._last = dr.opaque(mi.UInt32, self.P - 2)
        if self.M:
            self._M, self._M_last = dr.opaque(mi.Float, self.M), dr.opaque(mi.Float, self.M - 1)
        if self.M:
            first = np.searchsorted(points, np.arange(self.M) / self.M, side="right") - 1
            self.first = mi.UInt32(np.clip(first, 0, self.P - 2).astype(np.uint32))
        # the primal's records of interval j: kappa and c of points j and j + 1 interleaved,
        # [kappa_j, kappa_j+1, r_j, r_j+1, g_j, g_j+1, b_j, b_j+1], one packet gather (RECORD)
        self.records = None
        if kappa is None:
            nxt = np.minimum(np.arange(self.P) + 1, self.P - 1)
            cols = [k, c[:, 0], c[:, 1], c[:, 2]]
            r = np.stack([a for col in cols for a in (col, col[nxt])], axis=1).astype(np.float32)
            self.records = mi.Float(r.ravel())

    # -- evaluation ------------------------------------------------------------------
    def interval(self, s):
        """j in [0, P - 2] with p_j <= s < p_j+1 (clamped at the ends)."""
        X, P = self.X, self.P
        if P == 2:
            return mi.UInt32(0)
        if self.M:
            m = mi.UInt32(dr.clip(s * self._M, 0.0, self._M_last))
            j = dr.gather(mi.UInt32, self.first, m)
            nxt = dr.minimum(j + 1, self._last)
            return dr.select(dr.gather(mi.Float, X, nxt) <= s, nxt, j)
        # the largest j <= P - 2 with X[j] <= s (0 below X[0]), by halving steps from the
        # power of two above P - 2: its bound is opaque, so TFs whose counts share that power
        # share the kernel (dr.binary_search's literal bounds compiled one per TF)
        last = self._last
        j, step = mi.UInt32(0), 1 << max(int(P - 2).bit_length() - 1, 0)
        while step:
            cand = j + step
            ok = (cand <= last) & (dr.gather(mi.Float, X, dr.minimum(cand, last)) <= s)
            j = dr.select(ok, cand, j)
            step >>= 1
        return j

    def at(self, j, s):
        """(kappa, c) at s in interval j (the end values held outside the points)."""
        x0, k0, c0, x1, k1, c1 = self.span(j)
        w = dr.clip((s - x0) / (x1 - x0), 0.0, 1.0)
        return dr.lerp(k0, k1, w), dr.lerp(c0, c1, w)

    def __call__(self, s):
        """(kappa, c) at s, exactly."""
        return self.at(self.interval(s), s)

    def positive_bins(self, n=SKIP_BINS):
        """Per bin [j, j + 1] / n of s: is kappa > 0 anywhere on it (edges or a control point
        inside)?  Conservative where the TF touches zero at a point: skipping stays exact."""
        points, k, _ = self.host
        edges = np.linspace(0.0, 1.0, n + 1)
        ke = np.interp(edges, points, k)
        positive = (ke[:-1] > 0) | (ke[1:] > 0)
        inside = np.clip(np.floor(points * n).astype(np.int64), 0, n - 1)
        np.logical_or.at(positive, inside[k > 0], True)
        return positive

    def beyond(self, j, s, up):
        """The index of the first control point strictly beyond s (in interval j) upwards
        (P if none) or downwards (-1 if none)."""
        return self._beyond(j, dr.gather(mi.Float, self.X, j), dr.gather(mi.Float, self.X, j + 1), s, up)

    def _beyond(self, j, x_j, x_j1, s, up):
        """``beyond`` with interval j's ends x_j, x_j1 known."""
        j = mi.Int32(j)
        k_up = dr.select(s < x_j, j, dr.select(x_j1 > s, j + 1, self._P))
        k_dn = dr.select(s > x_j1, j + 1, dr.select(x_j < s, j, j - 1))
        return dr.select(up, k_up, k_dn)

    def point(self, k):
        """(p_k, kappa_k, c_k) of control point k (clamped to the points), and whether k is one."""
        kk = mi.UInt32(dr.clip(k, 0, self._P - 1))
        if self.records is not None:
            r = self._record(kk)
            return dr.gather(mi.Float, self.X, kk), r[0], mi.Color3f(r[2], r[4], r[6]), (k >= 0) & (k < self._P)
        return (dr.gather(mi.Float, self.X, kk), dr.gather(mi.Float, self.kappa, kk),
                dr.gather(mi.Color3f, self.color, kk), (k >= 0) & (k < self._P))

    def _record(self, j):
        """Interval j's record (``RECORD``), one packet gather."""
        return dr.gather(mi.ArrayXf, self.records, j, shape=(RECORD, dr.width(j)))

    def span_values(self, j):
        """(kappa_j, c_j, kappa_j+1, c_j+1): interval j's ends' values (the primal: one packet
        gather), where their positions are known."""
        if self.records is not None:
            r = self._record(j)
            return r[0], mi.Color3f(r[2], r[4], r[6]), r[1], mi.Color3f(r[3], r[5], r[7])
        _, k0, c0, _ = self.point(mi.Int32(j))
        _, k1, c1, _ = self.point(mi.Int32(j) + 1)
        return k0, c0, k1, c1

    def span(self, j):
        """(x_j, kappa_j, c_j, x_j+1, kappa_j+1, c_j+1): interval j's ends."""
        if self.records is not None:
            k0, c0, k1, c1 = self.span_values(j)
            return dr.gather(mi.Float, self.X, j), k0, c0, dr.gather(mi.Float, self.X, j + 1), k1, c1
        x0, k0, c0, _ = self.point(mi.Int32(j))
        x1, k1, c1, _ = self.point(mi.Int32(j) + 1)
        return x0, k0, c0, x1, k1, c1

    # -- the walk --------------------------------------------------------------------
    def walk(self, s_f, s_b, D, add, state):
        """Fold ``add(state, (kappa_a, c_a), (kappa_b, c_b), D_i, u_a, u_b)`` over the linear
        parts of a segment whose s runs linearly from s_f to s_b over length D (u_a, u_b:
        the part's ends as fractions of the segment), front to back."""
        up = s_b > s_f
        j_f = self.interval(s_f)
        x0, k0, c0, x1, k1, c1 = self.span(j_f)
        # the common case: no control point strictly between s_f and s_b (the first beyond s_f
        # either way is an end of its interval), one part from the interval's ends, no walk
        between = lambda x: dr.select(up, (x > s_f) & (x < s_b), (x < s_f) & (x > s_b))
        crosses = between(x0) | between(x1)
        inv_x = dr.select(x1 > x0, dr.rcp(dr.select(x1 > x0, x1 - x0, 1.0)), 0.0)
        at = lambda s_: (lambda w: (dr.lerp(k0, k1, w), dr.lerp(c0, c1, w)))(dr.clip((s_ - x0) * inv_x, 0.0, 1.0))
        kf, cf = at(s_f)
        one = add(state, (kf, cf), at(s_b), D, mi.Float(0.0), mi.Float(1.0))

        def walked(state, active):
            k = self._beyond(j_f, x0, x1, s_f, up)
            step = dr.select(up, mi.Int32(1), mi.Int32(-1))
            ds = s_b - s_f
            inv = dr.select(ds != 0.0, dr.rcp(dr.select(ds != 0.0, ds, 1.0)), 0.0)
            kb, cb = self(s_b)

            def body(k, a, ka, ca, u_a, active, state):
                x, k_x, c_x, valid = self.point(k)
                cross = valid & dr.select(up, x < s_b, x > s_b)
                b = dr.select(cross, x, s_b)
                k_b = dr.select(cross, k_x, kb)
                c_b = dr.select(cross, c_x, cb)
                u_b = dr.select(cross, (b - s_f) * inv, 1.0)
                new = add(state, (ka, ca), (k_b, c_b), D * (u_b - u_a), u_a, u_b)
                state = tuple(dr.select(active, n_, o_) for n_, o_ in zip(new, state))
                return k + step, b, k_b, c_b, u_b, active & cross, state

            loop = (k, s_f, kf, cf, mi.Float(0.0), active, tuple(state))
            return self._loop(loop, body, self.crossable + 1, "exact TF parts")
        if self.unrolled:   # every lane through both (see _branch)
            return self._both(~crosses, one, walked, state)

        def crossed(state, active):
            # most segments that cross a control point cross one: two parts, no loop (as in
            # walk_cubic, a packet with a lane that crosses two walks them all)
            k = self._beyond(j_f, x0, x1, s_f, up)
            x, k_x, c_x, valid = self.point(k)
            x_n, _, _, valid_n = self.point(k + dr.select(up, mi.Int32(1), mi.Int32(-1)))
            single = valid & between(x) & ~(valid_n & between(x_n))
            ds = s_b - s_f
            u_x = (x - s_f) * dr.select(ds != 0.0, dr.rcp(dr.select(ds != 0.0, ds, 1.0)), 0.0)
            two = add(state, (kf, cf), (k_x, c_x), D * u_x, mi.Float(0.0), u_x)
            two = add(two, (k_x, c_x), self(s_b), D * (1.0 - u_x), u_x, mi.Float(1.0))
            return self._branch(single | ~crosses, two, walked, state, "exact TF walk")
        return self._branch(~crosses, one, crossed, state, "exact TF crossing")

    def _branch(self, fast, fast_state, walked, state, label):
        """``fast_state`` where ``fast``, else ``walked(state, active)``, only in the SIMD packets
        that have a lane left for it (a symbolic branch).  A cell piece's derivative pass
        branches too: its terms are built and consumed in one scope, the compositor's
        (``compositing.py``), and Dr.Jit differentiates the branch both ways there (the walk's
        loop unrolled inside it).  Not where the voxels are differentiated (``branched``
        False), nor the linear walk's derivative pass: there the reverse pass fails to compile
        in Dr.Jit 1.5 ("Instruction does not dominate all uses"), so every lane goes through
        both."""
        if self.unrolled and not self.branched:
            return self._both(fast, fast_state, walked, state)
        return dr.if_stmt((tuple(state), tuple(fast_state)), fast, lambda _, f_: f_,
                          lambda st, _: walked(st, dr.full(mi.Bool, True, dr.width(st[-1]))), label=label)

    @staticmethod
    def _both(fast, fast_state, walked, state):
        """``_branch`` without the branch: every lane through both, ``fast_state`` selected."""
        return tuple(dr.select(fast, f_, w_) for f_, w_ in zip(fast_state, walked(state, ~fast)))

    def _loop(self, loop, body, bound, label):
        """Run ``body`` while loop[-2] (active): a symbolic loop, or in a derivative pass
        ``bound`` predicated iterations (reverse-mode AD does not cross a symbolic loop)."""
        if self.unrolled:
            for _ in range(bound):
                loop = body(*loop)
            return loop[-1]
        return dr.while_loop(loop, lambda *l: l[-2], lambda *l: body(*l), label=label)[-1]

# -- what each mode folds over the parts -----------------------------------------------------
def _over(state, C_i, alpha_i):
    """Front-to-back compositing of a part into (C, T)."""
    C, T = state
    return C + T * C_i, T * (1.0 - alpha_i)


def full(ltf, s_f, s_b, L):
    """(C, alpha) of full pre-integration (self-attenuation), exact: the parts composited
    front to back."""
    C, T = ltf.walk(s_f, s_b, L, lambda state, f, b, D, u_a, u_b: _over(state, *full_part(f, b, D)),
                    (mi.Color3f(0.0), mi.Float(1.0)))
    return C, 1.0 - T


def full_parts(ltf, s_f, s_b, L):
    """(C_f, C_b, A_f, A_b, alpha): the emission split by the weights 1 - u and u along the
    segment (interpolated lighting), of the TF's colour (C) and of white (A).  A part from u_a
    to u_b has the back weight u_a + (u_b - u_a) v, and int v c dA = alpha (c_a (1 - R - M) + c_b M)."""
    def add(state, f, b, D, u_a, u_b):
        C, C_b, A, A_b, T = state
        alpha, zeta, R, M = part(f[0], b[0], D)
        C_i = alpha * (b[1] + R * (f[1] - b[1]))
        Cv_i = alpha * (f[1] * (1.0 - R - M) + b[1] * M)
        w = u_b - u_a
        return (C + T * C_i, C_b + T * (u_a * C_i + w * Cv_i), A + T * alpha,
                A_b + T * (alpha * (u_a + w * (1.0 - R))), T * zeta)
    z = mi.Color3f(0.0)
    C, C_b, A, A_b, T = ltf.walk(s_f, s_b, L, add, (z, z, mi.Float(0.0), mi.Float(0.0), mi.Float(1.0)))
    return C - C_b, C_b, mi.Color3f(A - A_b), mi.Color3f(A_b), 1.0 - T


def nosa_part(f, b, D):
    """(C, alpha) of one linear part without self-attenuation: alpha exact, C = D mean kappa c."""
    m, _ = _nosa_part(f, b, D)
    return mi.Color3f(m[1], m[2], m[3]) * D, one_minus_exp(m[0] * D)


def mean1d_part(f, b, D):
    """(C, alpha) of one linear part: the means of 1 - exp(-kappa D) and c (1 - exp(-kappa D))."""
    m, _ = _mean1d_part(f, b, D)
    return mi.Color3f(m[1], m[2], m[3]), m[0]


def piece(ltf, cubic, D, K, linear_part, curved_part=None, j=None):
    """(C, alpha) of a cell piece (s the cubic ``cubic`` over length D): its parts between the
    cubic's extrema, u = j / K and its control-point crossings composited front to back, each
    by ``curved_part(f, b, D_i, curve)`` or else ``linear_part(f, b, D_i)``; ``j``: the
    interval its s-range is likely in, or that and its ends' positions (``LinearTF.first_crossing``)."""
    def add(state, f, b, D_i, u_a, u_b, curve, thin=False):
        return _over(state, *(curved_part(f, b, D_i, curve, thin) if curved_part is not None else linear_part(f, b, D_i)))
    C, T = ltf.walk_cubic(cubic, D, K, add, (mi.Color3f(0.0), mi.Float(1.0)), curved=curved_part is not None, j=j)
    return C, 1.0 - T


def _fold_means(ltf, s_f, s_b, L, part_means):
    """([mean], [back]) over [s_f, s_b] of the 4 integrands whose closed-form means over a
    linear part ``part_means(f, b)`` gives as ([int f], [int v f]): the length-weighted sum,
    the back moments int u f du with u = u_a + w v."""
    def add(state, f, b, D, u_a, u_b):
        m, v = part_means(f, b, L)
        w = u_b - u_a
        return tuple(x + w * y for x, y in zip(state[:4], m)) + \
            tuple(x + w * (u_a * y + w * z) for x, y, z in zip(state[4:], m, v))
    out = ltf.walk(s_f, s_b, L, add, tuple(mi.Float(0.0) for _ in range(8)))
    return list(out[:4]), list(out[4:])


def _nosa_part(f, b, L):
    (ka, ca), (kb, cb) = f, b
    kc = (ka * ca + kb * cb) / 3.0 + (ka * cb + kb * ca) / 6.0
    kc_v = (ka * ca + (ka * cb + kb * ca)) / 12.0 + kb * cb / 4.0
    return [0.5 * (ka + kb), kc.x, kc.y, kc.z], [ka / 6.0 + kb / 3.0, kc_v.x, kc_v.y, kc_v.z]


#: 3-point Gauss-Legendre on [0, 1]: exact for the degree-5 polynomials of a thin part
_GL3 = _gauss_legendre(3)


def _mean1d_part(f, b, L):
    """Means of 1 - exp(-kappa L) and c (1 - exp(-kappa L)) over a linear part, and their back
    moments: closed forms (phi), or Gauss-Legendre where the part is thin (k < 0.03, where the
    closed forms cancel and the integrands are polynomials to float32 precision)."""
    (ka, ca), (kb, cb) = f, b
    k_a, k_b = ka * L, kb * L
    p0, p1, p2 = _phi(k_a, k_b)
    dc = cb - ca
    A, A_v = 1.0 - p0, 0.5 - p1
    G = 0.5 * (ca + cb) - (ca * p0 + dc * p1)
    G_v = ca / 6.0 + cb / 3.0 - (ca * p1 + dc * p2)
    thin = dr.maximum(k_a, k_b) < 0.03
    qa, qv, qg, qgv = mi.Float(0.0), mi.Float(0.0), mi.Color3f(0.0), mi.Color3f(0.0)
    for x, w in _GL3:
        g = one_minus_exp(dr.lerp(k_a, k_b, x))
        c = dr.lerp(ca, cb, x)
        qa, qv, qg, qgv = qa + w * g, qv + w * x * g, qg + w * c * g, qgv + w * x * c * g
    A, A_v = dr.select(thin, qa, A), dr.select(thin, qv, A_v)
    G, G_v = dr.select(thin, qg, G), dr.select(thin, qgv, G_v)
    return [A, G.x, G.y, G.z], [A_v, G_v.x, G_v.y, G_v.z]


def nosa_means(ltf, s_f, s_b, L):
    return _fold_means(ltf, s_f, s_b, L, _nosa_part)


def mean1d_means(ltf, s_f, s_b, L):
    return _fold_means(ltf, s_f, s_b, L, _mean1d_part)
