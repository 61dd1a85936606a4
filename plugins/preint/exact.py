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

from .cubic import extrema, root, value_slope
from .weights import one_minus_exp, part, part_alpha

#: Newton steps of the cut's root (``first_crossing``): from the chord's guess on a piece
#: inside one cell, 4 land within float32's rounding of 8 (a lane they leave more than
#: CUT_TOL/2 from the point is not cut, and its walk is exact)
CUT_ROOT_STEPS = 4

#: Below this optical depth a curved part's colour is integrated over its exact profile
#: (``full_curved_part``); above, the part is nearly opaque and its colour is its front's
QUADRATURE_DEPTH = 4.0
#: How far (in s) a cell piece's part may reach past a control point and still be one part:
#: the march cuts a piece at its crossings (``first_crossing``), and the rest of it, a cubic of
#: its own, begins and ends within a few float32 ulps of the points it was cut at
CUT_TOL = 2e-6
#: Largest TF differentiated with the exact forms: a derivative pass unrolls the walk over
#: the parts (reverse-mode AD does not cross a symbolic loop), one part per control point.
MAX_GRAD_POINTS = 64
#: Bins of the skipping test: a bin is non-empty when kappa > 0 anywhere on it.
SKIP_BINS = 4096
#: Largest index from s to the control-point interval (uint32 entries, 256 KiB): with the
#: points at least two bins apart a lookup is two reads; closer points take a binary search.
MAX_INDEX_BINS = 1 << 16
#: Floats of a control point's record (10 used): a power of two, so that a gather of one is a
#: packet gather
RECORD = 16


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


class LinearTF:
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
        # the primal's records: point j and j + 1 side by side [p, kappa, c] x 2, padded to
        # RECORD floats, one packet gather (a power of two: one vector load a lane)
        self.records = None
        if kappa is None:
            r = np.concatenate([points[:, None], k[:, None], c], axis=1)
            r2 = np.concatenate([r, r[np.minimum(np.arange(self.P) + 1, self.P - 1)]], axis=1)
            r2 = np.concatenate([r2, np.zeros((self.P, RECORD - 10))], axis=1)
            self.records = mi.Float(r2.astype(np.float32).ravel())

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
            r = dr.gather(mi.ArrayXf, self.records, kk, shape=(RECORD, dr.width(kk)))
            return r[0], r[1], mi.Color3f(r[2], r[3], r[4]), (k >= 0) & (k < self._P)
        return (dr.gather(mi.Float, self.X, kk), dr.gather(mi.Float, self.kappa, kk),
                dr.gather(mi.Color3f, self.color, kk), (k >= 0) & (k < self._P))

    def span(self, j):
        """(x_j, kappa_j, c_j, x_j+1, kappa_j+1, c_j+1): interval j's ends, one gather."""
        if self.records is not None:
            r = dr.gather(mi.ArrayXf, self.records, j, shape=(RECORD, dr.width(j)))
            return r[0], r[1], mi.Color3f(r[2], r[3], r[4]), r[5], r[6], mi.Color3f(r[7], r[8], r[9])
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

    def walk_cubic(self, p, D, K, add, state, curved=False, j=None):
        """``walk`` along a cell piece whose s is the cubic p(u) = sum p_k u^k, u in [0, 1],
        over length D: cut at the cubic's extrema (each part monotone), at u = j / K, and at
        the control points it crosses -- found on the cubic itself (safeguarded Newton), so
        that a narrow TF peak lands where the cubic puts it; s is taken linear only between
        these cuts.  A piece whose s-range holds no control point (the common case) is one
        part and never walks, with K = 1 where it is monotone or ``curved`` (``add``
        integrates a thin part over its exact profile, which need not be monotone).  ``j``:
        the interval that ``first_crossing`` found the piece's s-range in (looked up if None)."""
        value, slope = value_slope(p)
        e_lo, e_hi = extrema(p)
        fast, fast_state = self._one_interval(p, value, e_lo, e_hi, D, K, add, state, curved, j)
        walk = lambda st, active: self._walk_cubic(p, value, slope, e_lo, e_hi, D, K, add, st, active)
        return self._branch(fast, fast_state, walk, state, "exact TF cubic walk")

    def _walk_cubic(self, p, value, slope, e_lo, e_hi, D, K, add, state, active):
        """``walk_cubic``'s walk for the lanes ``active``."""
        s0 = p[0]

        def next_break(u):
            grid = (dr.floor(u * K + 1e-4) + 1.0) / K
            ext = dr.select(e_lo > u + 1e-6, e_lo, dr.select(e_hi > u + 1e-6, e_hi, 2.0))
            return dr.minimum(dr.minimum(grid, ext), 1.0)

        def piece_end(u):
            # (u_e, s_e, its interval, kappa, c) of the monotone part's end
            u_e = next_break(u)
            s_e = value(u_e)
            j = self.interval(s_e)
            k_e, c_e = self.at(j, s_e)
            return u_e, s_e, j, k_e, c_e

        j0 = self.interval(s0)
        k0, c0 = self.at(j0, s0)
        u_e, s_e, j_e, k_e, c_e = piece_end(mi.Float(0.0))
        up = s_e > s0
        k = self.beyond(j0, s0, up)

        def body(u_a, s_a, ka, ca, u_e, s_e, j_e, k_e, c_e, k, active, state):
            up = s_e > s_a
            x, k_x, c_x, valid = self.point(k)
            cross = valid & dr.select(up, (x > s_a) & (x < s_e), (x < s_a) & (x > s_e))
            u_x = root(value, slope, x, u_a, u_e, s_a, s_e)
            u_b = dr.select(cross, u_x, u_e)
            s_b, k_b, c_b = dr.select(cross, x, s_e), dr.select(cross, k_x, k_e), dr.select(cross, c_x, c_e)
            new = add(state, *_curved(p, slope, u_a, u_b, s_a, s_b, (ka, ca), (k_b, c_b), D))
            state = tuple(dr.select(active, n_, o_) for n_, o_ in zip(new, state))
            # past the part's end: the next monotone part, its first crossing from s_e
            n_e, n_s, n_j, n_k, n_c = piece_end(u_e)
            k_next = self.beyond(j_e, s_e, n_s > s_e)
            more = cross | (u_e < 1.0)
            step = dr.select(up, mi.Int32(1), mi.Int32(-1))
            return (u_b, s_b, k_b, c_b,
                    dr.select(cross, u_e, n_e), dr.select(cross, s_e, n_s), dr.select(cross, j_e, n_j),
                    dr.select(cross, k_e, n_k), dr.select(cross, c_e, n_c),
                    dr.select(cross, k + step, k_next), active & more, state)

        loop = (mi.Float(0.0), s0, k0, c0, u_e, s_e, j_e, k_e, c_e, k, active, tuple(state))
        # bound: every crossable point up to three times (three monotone parts), K grid cuts
        return self._loop(loop, body, 3 * self.crossable + K + 3, "exact TF cubic parts")

    def first_crossing(self, p, u_a):
        """(u_b, j): u_b in (u_a, 1] where the cubic piece p crosses the first control point beyond
        s(u_a) towards s(1), more than CUT_TOL in s from either, 1 where there is none; j the
        interval s lies in just past u_a, which [u_a, u_b] lies in unless an extremum takes it out
        (``_one_interval`` checks, and reads it instead of looking it up again).  The march
        composites [u_a, u_b] and then the rest, one part an iteration, so a piece that holds a
        point costs a lane one more iteration, not every lane of its packet a walk.  (A piece
        with an extremum may cross other points first, or this one again: ``walk_cubic`` walks
        such a part; the root is then one of the crossings, and each is exact.)"""
        p = tuple(dr.detach(c) for c in p)
        value, slope = value_slope(p)
        s_a, s1 = value(u_a), value(mi.Float(1.0))
        up = s1 > s_a
        s_from = s_a + dr.select(up, CUT_TOL, -CUT_TOL)          # past a point it was cut at
        # the first point beyond s_from is an end of its interval (two reads of the points, not
        # records); below s_from's interval's front going down (s_from on a point) it is the
        # one before, which is not read: that piece is not cut, and the walk takes it
        j = self.interval(s_from)
        x0, x1 = dr.gather(mi.Float, self.X, j), dr.gather(mi.Float, self.X, j + 1)
        x = dr.select(up, dr.select(s_from < x0, x0, x1), dr.select(s_from > x1, x1, x0))
        cut = dr.select(up, (x > s_from) & (x < s1 - CUT_TOL), (x < s_from) & (x > s1 + CUT_TOL))

        def at_point(u_a, x, s_a, s1):
            # a cut only where the root lands on the point (then the next cut is at another
            # point: at most one a control point a piece) and leaves a rest (u_b > u_a)
            u = root(value, slope, x, u_a, mi.Float(1.0), s_a, s1, CUT_ROOT_STEPS)
            return dr.select((dr.abs(value(u) - x) <= 0.5 * CUT_TOL) & (u > u_a), u, 1.0)
        return dr.if_stmt((u_a, x, s_a, s1), cut, at_point, lambda *_: mi.Float(1.0), label="exact TF cut"), j

    def _one_interval(self, p, value, e_lo, e_hi, D, K, add, state, curved, j=None):
        """(fast, state): the piece as one part where its s-range [s_lo, s_hi] holds no control
        point strictly inside -- kappa and c are then linear in s over the whole piece, and the
        interval's ends (one gather) give them at any s -- and where one part integrates it
        as the walk would: K = 1, and a monotone s or a thin part of a ``curved`` fold.  ``j``:
        the interval to try (``first_crossing``'s): where the range does not lie in it, the
        piece walks (exact as well)."""
        if K != 1:
            return mi.Bool(False), state
        p0, p1, p2, p3 = p
        s1 = value(mi.Float(1.0))
        has = lambda e: e < 1.5
        v_lo, v_hi = value(dr.select(has(e_lo), e_lo, 0.0)), value(dr.select(has(e_hi), e_hi, 0.0))
        s_lo = dr.minimum(dr.minimum(p0, s1), dr.minimum(v_lo, v_hi))
        s_hi = dr.maximum(dr.maximum(p0, s1), dr.maximum(v_lo, v_hi))
        # within CUT_TOL of a point counts as on it (the rest of a cut piece: ``first_crossing``)
        tol = dr.minimum(CUT_TOL, 0.5 * (s_hi - s_lo))
        s_lo, s_hi = s_lo + tol, s_hi - tol
        j = self.interval(s_lo) if j is None else mi.UInt32(j)
        x0, k0, c0, x1, k1, c1 = self.span(j)
        inside = (s_lo >= x0) & (s_hi <= x1) & (x1 > x0)
        # in the interval, or beyond the TF's first or last point (no point inside either way)
        one = inside | ((j == 0) & (s_hi <= x0)) | ((j == self._last) & (s_lo >= x1))
        inv = dr.select(inside, dr.rcp(dr.select(inside, x1 - x0, 1.0)), 0.0)
        g, g_c = (k1 - k0) * inv, (c1 - c0) * inv                  # d kappa / ds, d c / ds
        outside = dr.select(s_lo < x0, 0.0, 1.0)          # beyond the TF's ends: its end values

        def at(s_):
            # not clipped to the interval: the rest of a cut piece begins and ends within
            # CUT_TOL of its points, and a derivative pass differentiates kappa there along
            # the interval's own slope (a clip's is 0 on one side, as float rounding falls)
            w = dr.select(inside, (s_ - x0) * inv, outside)
            return dr.maximum(dr.lerp(k0, k1, w), 0.0), dr.lerp(c0, c1, w)
        (ka, ca), (kb, cb) = at(p0), at(s1)
        # the exact optical depth: the chord's kappa profile scaled to the mean of kappa(s(u))
        dev = -p2 / 6.0 - p3 / 4.0                  # mean s - the chord's mean
        mean = 0.5 * (ka + kb)
        f = dr.select(mean > 0.0, dr.maximum(1.0 + g * dev / dr.maximum(mean, 1e-30), 0.0), 1.0)
        monotone = ~has(e_lo)
        if curved:
            monotone |= D * mean * f < QUADRATURE_DEPTH
        curve = Curve(p1, p2, p3, ka, g, ca, g_c)
        return one & monotone, add(state, (ka * f, ca), (kb * f, cb), D, mi.Float(0.0), mi.Float(1.0), curve)


def _curved(p, slope, u_a, u_b, s_a, s_b, f, b, D):
    """``add``'s arguments after the state for the part u in [u_a, u_b] of the cubic piece p
    (length D) from s_a to s_b, kappa and c linear in s from f = (kappa, c) to b there.
    kappa is linear in s, s is not linear in u: the part's mean kappa is the chord's plus
    (dkappa/ds) (mean s - chord's mean), and mean s - chord's mean is -q2 / 6 - q3 / 4 for
    the cubic's Taylor terms at u_a; the part's kappa profile is scaled to that mean (a scale
    keeps it >= 0 where a peak's foot is 0): its optical depth is then exact."""
    _, _, p2, p3 = p
    (ka, ca), (kb, cb) = f, b
    du = u_b - u_a
    q2, q3 = (p2 + 3.0 * p3 * u_a) * du * du, p3 * du * du * du
    dev = -q2 / 6.0 - q3 / 4.0
    ds = s_b - s_a
    flat = dr.abs(ds) <= 1e-7
    per_ds = lambda x: dr.select(flat, 0.0, x / dr.select(flat, 1.0, ds))     # d(x)/ds of the part
    g = per_ds(kb - ka)
    mean = 0.5 * (ka + kb)
    scale = dr.select(mean > 0.0, dr.maximum(1.0 + g * dev / dr.maximum(mean, 1e-30), 0.0), 1.0)
    # the part's exact profile: s - s_a = q1 v + q2 v^2 + q3 v^3 on v in [0, 1], kappa and c
    # linear in s (a mode may integrate it itself: ``Curve``)
    curve = Curve(slope(u_a) * du, q2, q3, ka, g, ca, per_ds(cb - ca))
    return (ka * scale, ca), (kb * scale, cb), D * du, u_a, u_b, curve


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


def full_part(f, b, D):
    """(C, alpha) of one linear part, self-attenuating (full pre-integration)."""
    alpha, _, R, _ = part(f[0], b[0], D)
    return alpha * (b[1] + R * (f[1] - b[1])), alpha


def nosa_part(f, b, D):
    """(C, alpha) of one linear part without self-attenuation: alpha exact, C = D mean kappa c."""
    m, _ = _nosa_part(f, b, D)
    return mi.Color3f(m[1], m[2], m[3]) * D, one_minus_exp(m[0] * D)


def mean1d_part(f, b, D):
    """(C, alpha) of one linear part: the means of 1 - exp(-kappa D) and c (1 - exp(-kappa D))."""
    m, _ = _mean1d_part(f, b, D)
    return mi.Color3f(m[1], m[2], m[3]), m[0]


class Curve:
    """A part of a cubic piece as it is: s - s_a = q1 v + q2 v^2 + q3 v^3 for v in [0, 1],
    kappa = kappa_a + g (s - s_a), c = c_a + g_c (s - s_a)."""

    def __init__(self, q1, q2, q3, kappa_a, g, c_a, g_c):
        self.q1, self.q2, self.q3, self.kappa_a, self.g, self.c_a, self.g_c = q1, q2, q3, kappa_a, g, c_a, g_c

    def ds(self, v):
        return ((self.q3 * v + self.q2) * v + self.q1) * v

    def depth(self, v):
        """int_0^v kappa dv' (per unit of the part's length): exact, a quartic."""
        return v * (self.kappa_a + self.g * v * (self.q1 / 2.0 + v * (self.q2 / 3.0 + v * (self.q3 / 4.0))))


#: Gauss-Legendre on [0, 1], 5 nodes: a thin curved part's emission integrand is smooth
_GL5 = _gauss_legendre(5)


def full_curved_part(f, b, D, curve):
    """(C, alpha) of a part of a cubic piece, self-attenuating: alpha from the exact optical
    depth; C by quadrature of c kappa e^-tau over the part's exact profile where the part is thin
    (optical depth < QUADRATURE_DEPTH: near an extremum of s(t), s is quadratic in t at every scale, and
    no linear profile holds the colour's distribution), else the linear profile's closed form
    (an opaque part's colour is its front's).  The closed form's weight lookup runs only in the
    SIMD packets that hold a thick part (a symbolic branch): a thin part, nearly every one,
    never reads the weight table."""
    alpha = part_alpha(f[0], b[0], D)
    tau1 = D * curve.depth(1.0)
    # the emission's weights kappa e^-tau at the nodes, normalised to the exact alpha: C is
    # alpha times their weighted mean colour (exact for a constant c at any depth)
    # (c is linear in s on the part: the weighted mean colour is c at the weighted mean of s)
    S, W = mi.Float(0.0), mi.Float(0.0)
    for v, w in _GL5:
        ds = curve.ds(v)
        weight = w * dr.maximum(curve.kappa_a + curve.g * ds, 0.0) * dr.exp(-D * curve.depth(v))
        S += weight * ds
        W += weight
    C_q = alpha * (curve.c_a + curve.g_c * (S / dr.maximum(W, 1e-30)))
    thin = (tau1 < QUADRATURE_DEPTH) & (W > 0.0)
    lin = lambda f, b, D, C_q: full_part(f, b, D)[0]
    C = dr.if_stmt((f, b, D, C_q), ~thin, lin, lambda f, b, D, C_q: C_q, label="thick curved part")
    return C, alpha


def piece(ltf, cubic, D, K, linear_part, curved_part=None, j=None):
    """(C, alpha) of a cell piece (s the cubic ``cubic`` over length D): its parts between the
    cubic's extrema, u = j / K and its control-point crossings composited front to back, each
    by ``curved_part(f, b, D_i, curve)`` or else ``linear_part(f, b, D_i)``; ``j``: the
    interval its s-range is likely in (``LinearTF.first_crossing``)."""
    def add(state, f, b, D_i, u_a, u_b, curve):
        return _over(state, *(curved_part(f, b, D_i, curve) if curved_part is not None else linear_part(f, b, D_i)))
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
