"""The cubic s(u) = p0 + p1 u + p2 u^2 + p3 u^3, u in [0, 1], of a cell piece (the trilinear
scalar along a ray inside one cell, ``segments.CubicSegments.piece_cubic``): its value and
slope, its extrema, a root on a monotone stretch, and the cubic of a sub-range."""
import drjit as dr

#: Safeguarded Newton steps that find a control-point crossing on a monotone cubic part
ROOT_STEPS = 8


def value_slope(p):
    """(value, slope) of the cubic sum p_k u^k as functions of u."""
    p0, p1, p2, p3 = p
    return (lambda u: ((p3 * u + p2) * u + p1) * u + p0), (lambda u: (3.0 * p3 * u + 2.0 * p2) * u + p1)


def extrema(p):
    """(e_lo, e_hi): the cubic's extrema in (0, 1), roots of 3 p3 u^2 + 2 p2 u + p1 (2: none),
    by the cancellation-free form of the quadratic's roots."""
    _, p1, p2, p3 = p
    a, b, c = 3.0 * p3, 2.0 * p2, p1
    disc = b * b - 4.0 * a * c
    sq = dr.sqrt(dr.maximum(disc, 0.0))
    q = -0.5 * (b + dr.copysign(sq, b))
    quad = dr.abs(a) > 1e-12 * (dr.abs(b) + dr.abs(c))
    r1 = dr.select(quad, q / dr.select(a != 0.0, a, 1.0), dr.select(b != 0.0, -c / dr.select(b != 0.0, b, 1.0), 2.0))
    r2 = dr.select(quad & (q != 0.0), c / dr.select(q != 0.0, q, 1.0), 2.0)
    ok = lambda r: (disc >= 0.0) & (r > 1e-6) & (r < 1.0 - 1e-6)
    r1, r2 = dr.select(ok(r1), r1, 2.0), dr.select(ok(r2), r2, 2.0)
    return dr.minimum(r1, r2), dr.maximum(r1, r2)


def root(value, slope, x, lo, hi, s_lo, s_hi, steps=ROOT_STEPS):
    """u in [lo, hi] with value(u) = x, the cubic monotone there from s_lo to s_hi: ``steps``
    Newton steps from the chord's guess, kept inside the shrinking bracket (a step outside it
    bisects)."""
    u = lo + (hi - lo) * dr.clip((x - s_lo) / dr.select(s_hi != s_lo, s_hi - s_lo, 1.0), 0.0, 1.0)
    rising = s_hi > s_lo
    for _ in range(steps):
        f = value(u) - x
        below = dr.select(rising, f < 0.0, f > 0.0)
        lo, hi = dr.select(below, u, lo), dr.select(below, hi, u)
        fp = slope(u)
        n = u - f / dr.select(fp != 0.0, fp, 1.0)
        u = dr.select((fp != 0.0) & (n >= lo) & (n <= hi), n, 0.5 * (lo + hi))
    return u


def restrict(p, u_a, u_b):
    """The cubic p(u_a + (u_b - u_a) v) in v in [0, 1] (p itself, bit for bit, on [0, 1])."""
    p0, p1, p2, p3 = p
    h = u_b - u_a
    return (((p3 * u_a + p2) * u_a + p1) * u_a + p0, ((3.0 * p3 * u_a + 2.0 * p2) * u_a + p1) * h,
            (p2 + 3.0 * p3 * u_a) * (h * h), p3 * (h * h * h))
