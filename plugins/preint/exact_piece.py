"""Exact integration of a cell piece (``segments="cubic"``) with a piecewise-linear TF.

Inside one cell of the dual grid the trilinear scalar along a ray is a cubic s(u), u in
[0, 1] (``segments.CubicSegments``).  The march cuts a piece at the first control point it
crosses (``first_crossing``) and composites the rest in its next iteration, so a part nearly
always lies in one TF interval: kappa and c are linear in s there, the optical depth is exact
from the cubic's mean, and the colour of a thin part is integrated over its exact profile
(``full_curved_part``).  A part whose s-range still holds a point, or a thick part where s is
not monotone, walks: cut at the cubic's extrema and crossings, each part's kappa profile
scaled to its exact mean (``_curved``).  ``CubicPieces`` is mixed into ``exact.LinearTF``.
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from .cubic import extrema, root, value_slope
from .weights import full_part, part_alpha

#: Newton steps of the cut's root (``first_crossing``): from the chord's guess on a piece
#: inside one cell, 3 land within float32's rounding of 8 (a lane they leave more than
#: CUT_TOL/2 from the point is not cut, and its walk is exact; on the profile scene the
#: parts that walk are as many with 3 steps as with 4: 6295 and 6332 of 17.1 million)
CUT_ROOT_STEPS = 3
#: Below this optical depth a curved part's colour is integrated over its exact profile
#: (``full_curved_part``); above, the part is nearly opaque and its colour is its front's
QUADRATURE_DEPTH = 4.0
#: How far (in s) a cell piece's part may reach past a control point and still be one part:
#: the march cuts a piece at its crossings (``first_crossing``), and the rest of it, a cubic of
#: its own, begins and ends within a few float32 ulps of the points it was cut at
CUT_TOL = 2e-6


class CubicPieces:
    """``LinearTF``'s walks along a cell piece (it supplies the control points, ``interval``,
    ``span``, ``point``, ``beyond`` and the branch and loop forms)."""

    def walk_cubic(self, p, D, K, add, state, curved=False, j=None):
        """``walk`` along a cell piece whose s is the cubic p(u) = sum p_k u^k, u in [0, 1],
        over length D: cut at the cubic's extrema (each part monotone), at u = j / K, and at
        the control points it crosses -- found on the cubic itself (safeguarded Newton), so
        that a narrow TF peak lands where the cubic puts it; s is taken linear only between
        these cuts.  A piece whose s-range holds no control point (the common case) is one
        part and never walks: ``_one_part`` takes it where it is thin (``curved``: ``add``
        integrates it over its exact profile, which need not be monotone) or monotone, with no
        extrema found; the other lanes of a SIMD packet that has any take the rest of the walk
        in a branch (a derivative pass finds the extrema of every piece: one branch, cheaper
        there).  ``j``: the interval that ``first_crossing`` found the piece's s-range in, or
        (j, p_j, p_j+1) with its ends' positions (looked up if None)."""
        def with_extrema(state):
            # a thick part (its closed form, where s is monotone), or the walk
            value, slope = value_slope(p)
            e_lo, e_hi = extrema(p)
            one, one_state = self._one_interval(p, value, e_lo, e_hi, D, K, add, state, curved, j)
            walk = lambda st, act: self._walk_cubic(p, value, slope, e_lo, e_hi, D, K, add, st, act)
            return self._branch(one, one_state, walk, state, "exact TF cubic walk")
        if self.unrolled:
            # a derivative pass: one branch (nested ones made a comb TF's gradient 11 % dearer)
            return with_extrema(state)
        fast, fast_state = self._one_part(p, D, K, add, state, curved, j)
        return self._branch(fast, fast_state, lambda st, active: with_extrema(st), state, "exact TF cubic piece")

    def _one_part(self, p, D, K, add, state, curved, j=None):
        """(fast, state): the piece as one part where its s-range lies in one TF interval and
        one part integrates it as the walk would (K = 1; thin with ``curved``, else monotone),
        found without the cubic's extrema: s is monotone on [0, 1] where s' = p1 + 2 p2 u +
        3 p3 u^2 keeps p1's sign, |p1| > 2 |p2| + 3 |p3| (its range is then its ends'), and
        elsewhere the range is its chord's widened by a bound of the deviation from it,
        s - chord = (u^2 - u) (p2 + p3 (u + 1)), |u^2 - u| <= 1/4.  A lane it leaves walks
        (``_one_interval`` decides with the extrema, as exactly)."""
        if K != 1:
            return mi.Bool(False), state
        p0, p1, p2, p3 = p
        s1 = p0 + p1 + p2 + p3
        monotone = dr.abs(p1) > 2.0 * dr.abs(p2) + 3.0 * dr.abs(p3)
        B = dr.select(monotone, 0.0, 0.25 * dr.maximum(dr.abs(p2 + p3), dr.abs(p2 + 2.0 * p3)))
        s_lo, s_hi = dr.minimum(p0, s1) - B, dr.maximum(p0, s1) + B
        fast, f, b, g, g_c = self._linear_over(s_lo, s_hi, p0, s1, j)
        depth, state = _as_one_part(p, D, add, state, f, b, g, g_c, thin=curved)
        return fast & ((depth < QUADRATURE_DEPTH) if curved else monotone), state

    def _linear_over(self, s_lo, s_hi, s_a, s_b, j=None):
        """(one, (kappa, c) at s_a, at s_b, dkappa/ds, dc/ds): whether [s_lo, s_hi] holds no
        control point strictly inside (within CUT_TOL of a point counts as on it: the rest of a
        cut piece), in interval j (its lookup if None), or beyond the TF's first or last point;
        kappa and c are then linear in s there, from the interval's ends (one gather)."""
        tol = dr.minimum(CUT_TOL, 0.5 * (s_hi - s_lo))
        s_lo, s_hi = s_lo + tol, s_hi - tol
        if isinstance(j, tuple):      # the interval and its ends' positions (``first_crossing``)
            j, x0, x1 = j
            k0, c0, k1, c1 = self.span_values(j)
        else:
            j = self.interval(s_lo) if j is None else mi.UInt32(j)
            x0, k0, c0, x1, k1, c1 = self.span(j)
        inside = (s_lo >= x0) & (s_hi <= x1) & (x1 > x0)
        one = inside | ((j == 0) & (s_hi <= x0)) | ((j == self._last) & (s_lo >= x1))
        inv = dr.select(inside, dr.rcp(dr.select(inside, x1 - x0, 1.0)), 0.0)
        outside = dr.select(s_lo < x0, 0.0, 1.0)          # beyond the TF's ends: its end values

        def at(s_):
            # not clipped to the interval: the rest of a cut piece begins and ends within
            # CUT_TOL of its points, and a derivative pass differentiates kappa there along
            # the interval's own slope (a clip's is 0 on one side, as float rounding falls)
            w = dr.select(inside, (s_ - x0) * inv, outside)
            return dr.maximum(dr.lerp(k0, k1, w), 0.0), dr.lerp(c0, c1, w)
        return one, at(s_a), at(s_b), (k1 - k0) * inv, (c1 - c0) * inv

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
        """(u_b, j, p_j, p_j+1): u_b in (u_a, 1] where the cubic piece p crosses the first control
        point beyond s(u_a) towards s(1), more than CUT_TOL in s from either, 1 where there is none;
        j the interval s lies in just past u_a, which [u_a, u_b] lies in unless an extremum takes it
        out (``_one_part`` checks, and reads it and its ends instead of looking them up again).  The march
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
        return dr.if_stmt((u_a, x, s_a, s1), cut, at_point, lambda *_: mi.Float(1.0), label="exact TF cut"), j, x0, x1

    def _one_interval(self, p, value, e_lo, e_hi, D, K, add, state, curved, j=None):
        """(fast, state): ``_one_part`` with the cubic's extrema: the piece as one part where its
        s-range holds no control point strictly inside and one part integrates it as the walk
        would: K = 1, and a monotone s or a thin part of a ``curved`` fold (a thick one by its
        linear profile's closed form)."""
        if K != 1:
            return mi.Bool(False), state
        p0 = p[0]
        s1 = value(mi.Float(1.0))
        has = lambda e: e < 1.5
        v_lo, v_hi = value(dr.select(has(e_lo), e_lo, 0.0)), value(dr.select(has(e_hi), e_hi, 0.0))
        s_lo = dr.minimum(dr.minimum(p0, s1), dr.minimum(v_lo, v_hi))
        s_hi = dr.maximum(dr.maximum(p0, s1), dr.maximum(v_lo, v_hi))
        one, f, b, g, g_c = self._linear_over(s_lo, s_hi, p0, s1, j)
        depth, state = _as_one_part(p, D, add, state, f, b, g, g_c)
        monotone = ~has(e_lo)
        if curved:
            monotone |= depth < QUADRATURE_DEPTH
        return one & monotone, state


def _mean_scale(ka, kb, g, q2, q3):
    """(mean, scale): the chord's mean kappa over a part, and the scale of its kappa profile
    to the exact mean of kappa(s(u)): kappa is linear in s, s is not linear in u, and mean s -
    the chord's mean is -q2 / 6 - q3 / 4 for the cubic's Taylor terms at the part's front (a
    scale keeps kappa >= 0 where a peak's foot is 0): its optical depth is then exact."""
    mean = 0.5 * (ka + kb)
    return mean, dr.select(mean > 0.0, dr.maximum(1.0 + g * (-q2 / 6.0 - q3 / 4.0) / dr.maximum(mean, 1e-30), 0.0), 1.0)


def _as_one_part(p, D, add, state, f, b, g, g_c, thin=False):
    """(optical depth, ``add``'s state): the whole piece p (length D) as one part, kappa and c
    linear in s from f = (kappa, c) at its front to b at its back (slopes g, g_c)."""
    _, p1, p2, p3 = p
    (ka, ca), (kb, cb) = f, b
    mean, scale = _mean_scale(ka, kb, g, p2, p3)
    curve = Curve(p1, p2, p3, ka, g, ca, g_c)
    return D * mean * scale, add(state, (ka * scale, ca), (kb * scale, cb), D, mi.Float(0.0), mi.Float(1.0), curve,
                                 thin=thin)


def _curved(p, slope, u_a, u_b, s_a, s_b, f, b, D):
    """``add``'s arguments after the state for the part u in [u_a, u_b] of the cubic piece p
    (length D) from s_a to s_b, kappa and c linear in s from f = (kappa, c) to b there; its
    kappa profile scaled to its exact mean (``_mean_scale``)."""
    _, _, p2, p3 = p
    (ka, ca), (kb, cb) = f, b
    du = u_b - u_a
    q2, q3 = (p2 + 3.0 * p3 * u_a) * du * du, p3 * du * du * du
    ds = s_b - s_a
    flat = dr.abs(ds) <= 1e-7
    per_ds = lambda x: dr.select(flat, 0.0, x / dr.select(flat, 1.0, ds))     # d(x)/ds of the part
    g = per_ds(kb - ka)
    _, scale = _mean_scale(ka, kb, g, q2, q3)
    # the part's exact profile: s - s_a = q1 v + q2 v^2 + q3 v^3 on v in [0, 1], kappa and c
    # linear in s (a mode may integrate it itself: ``Curve``)
    curve = Curve(slope(u_a) * du, q2, q3, ka, g, ca, per_ds(cb - ca))
    return (ka * scale, ca), (kb * scale, cb), D * du, u_a, u_b, curve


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


def _gauss_lobatto(n):
    """n-point Gauss-Lobatto rule on [0, 1] (its ends and the roots of P'_{n-1}; exact for
    degree 2 n - 3): ((node, weight), ...) as Python floats."""
    legendre = np.polynomial.legendre
    c = np.zeros(n)
    c[-1] = 1.0
    x = np.concatenate([[-1.0], np.sort(legendre.legroots(legendre.legder(c))), [1.0]])
    w = 2.0 / (n * (n - 1) * legendre.legval(x, c) ** 2)
    return tuple((float((u + 1) / 2), float(v / 2)) for u, v in zip(x, w))


#: Gauss-Lobatto on [0, 1], 6 nodes (exact for degree 9, as 5-point Gauss-Legendre): a thin
#: curved part's emission integrand is smooth, and at the ends the attenuation is known (1,
#: and 1 - alpha), so the rule takes four exponentials, Gauss-Legendre's five
_LOBATTO6 = _gauss_lobatto(6)


def full_curved_part(f, b, D, curve, thin=False):
    """(C, alpha) of a part of a cubic piece, self-attenuating: alpha from the exact optical
    depth; C by quadrature of c kappa e^-tau over the part's exact profile where the part is thin
    (optical depth < QUADRATURE_DEPTH: near an extremum of s(t), s is quadratic in t at every scale, and
    no linear profile holds the colour's distribution), else the linear profile's closed form
    (an opaque part's colour is its front's).  The closed form's weight lookup runs only in the
    SIMD packets that hold a thick part (a symbolic branch); ``thin``: the part is known thin
    (``CubicPieces._one_part``), no branch."""
    alpha = part_alpha(f[0], b[0], D)
    # the emission's weights kappa e^-tau at the nodes, normalised to the exact alpha: C is
    # alpha times their weighted mean colour (exact for a constant c at any depth)
    # (c is linear in s on the part: the weighted mean colour is c at the weighted mean of s)
    S, W = mi.Float(0.0), mi.Float(0.0)
    for v, w in _LOBATTO6:
        ds = curve.ds(v) if v > 0.0 else mi.Float(0.0)
        attenuation = 1.0 if v == 0.0 else (1.0 - alpha) if v == 1.0 else dr.exp(-D * curve.depth(v))
        weight = w * dr.maximum(curve.kappa_a + curve.g * ds, 0.0) * attenuation
        S += weight * ds
        W += weight
    C_q = alpha * (curve.c_a + curve.g_c * (S / dr.maximum(W, 1e-30)))
    if thin:
        return C_q, alpha
    thin = (D * curve.depth(1.0) < QUADRATURE_DEPTH) & (W > 0.0)
    lin = lambda f, b, D, C_q: full_part(f, b, D)[0]
    C = dr.if_stmt((f, b, D, C_q), ~thin, lin, lambda f, b, D, C_q: C_q, label="thick curved part")
    return C, alpha
