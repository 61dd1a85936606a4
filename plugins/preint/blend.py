"""Blend modes: a statistic of the scalar along the ray, classified once (VTK's blend modes).

``composite`` is the emission-absorption integral (compositing.py).  The others reduce the
trilinear scalar s(t) over the ray's path inside the volume -- ``mip`` its maximum,
``minip`` its minimum, ``average`` its path-length mean (1/L) int s dt -- and map that one
value s* through the TF:

    pixel = alpha(s*) c(s*) + (1 - alpha(s*)) L_bg,   alpha(s*) = 1 - exp(-kappa(s*) l),

with l one voxel length (the smallest voxel edge).  Each is exact within a segment: the
march hands the compositor the cubic pieces of ``segments="cubic"`` (s along a piece inside
one cell is the cubic p0 + p1 u + p2 u^2 + p3 u^3 of the cell's 8 voxels, u in [0, 1]),
whose extrema are the ends and the roots of p' in (0, 1), and whose mean is
p0 + p1/2 + p2/3 + p3/4.  Nothing is skipped (a cell whose TF is transparent can still
hold the maximum) and nothing terminates early (T stays 1).  A new mode is one class and
an entry of ``BLENDS``.
"""
import drjit as dr
import mitsuba as mi

from .cubic import extrema, value_slope
from .weights import one_minus_exp


class Integral:
    """``composite``: the emission-absorption integral, composited by the march's own
    compositor (compositing.py): lit, differentiable, brickable, it skips empty space."""
    name = "composite"
    composites = True
    differentiable = brickable = True


class Blend:
    """A compositor of cubic pieces into one statistic ``v`` (with ``n``, the path length
    where it needs one).  The march reads ``T`` for early termination: always 1 here."""
    composites = False
    differentiable = brickable = False
    wants_cubic = True
    DRJIT_STRUCT = {"v": mi.Float, "n": mi.Float}

    def __init__(self, v=None, n=None):
        self.v = mi.Float(self.start) if v is None else v
        self.n = mi.Float(0.0) if n is None else n

    @property
    def T(self):
        return mi.Float(1.0)

    def statistic(self):
        """(s*, the ray met the volume)."""
        return self.v, self.n > 0.0


class Maximum(Blend):
    name = "mip"
    start = -float("inf")

    @staticmethod
    def extreme(a, b):
        return dr.maximum(a, b)

    def add_cubic(self, p, dt):
        """The piece's extremum: at its ends or at the roots of p' inside it."""
        e1, e2 = extrema(p)
        value, _ = value_slope(p)
        v = self.extreme(p[0], p[0] + p[1] + p[2] + p[3])
        v = dr.select(e1 < 2.0, self.extreme(v, value(e1)), v)
        v = dr.select(e2 < 2.0, self.extreme(v, value(e2)), v)
        on = dt > 0.0
        return type(self)(dr.select(on, self.extreme(self.v, v), self.v), dr.select(on, self.n + dt, self.n))


class Minimum(Maximum):
    name = "minip"
    start = float("inf")

    @staticmethod
    def extreme(a, b):
        return dr.minimum(a, b)


class Average(Blend):
    """v: int s dt so far, n: the path length; s* = v / n."""
    name = "average"
    start = 0.0

    def add_cubic(self, p, dt):
        on = dt > 0.0
        mean = p[0] + p[1] * 0.5 + p[2] * (1.0 / 3.0) + p[3] * 0.25
        return Average(dr.select(on, dr.fma(mean, dt, self.v), self.v), dr.select(on, self.n + dt, self.n))

    def statistic(self):
        met = self.n > 0.0
        return self.v / dr.select(met, self.n, 1.0), met


#: The registry: a blend mode's name -> its class (the integral's, or a statistic's compositor).
BLENDS = {b.name: b for b in (Integral, Maximum, Minimum, Average)}


def classify(acc, ltf, voxel_length):
    """(C, alpha) of the statistic: alpha(s*) = 1 - exp(-kappa(s*) voxel_length), C = alpha c(s*)
    (0 where the ray missed the volume)."""
    s, met = acc.statistic()
    kappa, c = ltf(dr.select(met, s, 0.0))
    alpha = dr.select(met, one_minus_exp(kappa * voxel_length), 0.0)
    return c * alpha, alpha
