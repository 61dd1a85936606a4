"""The march: front-to-back compositing of a wavefront's segments, for every segment kind.

One symbolic loop (``march``) drives a segment iterator (``segments.py``) and a compositor
(``compositing.py``): it pipelines, composites, terminates early and counts fetches once,
for the primal and the derivative passes alike.  What a wavefront is marched with -- the
shader, the in-scattered light, the lighting flags, jitter, termination, the macro grid --
is a :class:`Wavefront`, passed in, never written onto the integrator or the classifier.
"""
import drjit as dr
import mitsuba as mi

from .compositing import Composite
from .geometry import box_segment
from .segments import SegmentRay


class Wavefront:
    """How one wavefront of rays is marched (read-only once made; ``replace`` makes another).
    Not a dataclass: Dr.Jit traverses dataclasses as loop and branch state, and this is a
    Python-level switchboard, not a Dr.Jit value."""
    FIELDS = {
        "segments": None,        # the segment kind's class (segments.SEGMENTS)
        "ert": 0.0,              # early ray termination below this transmittance
        "jitter": False,         # the first segment's length is a random fraction of d
        "grid": None,            # the macro grid when skipping, else None
        "cubic_parts": 8,        # segments="cubic": linear parts a piece is integrated as
        "emission": True,        # the TF's emission counts in lit segments
        "shader": None,          # a shading.Shader: samples are LitSample records
        "volume_lit": False,     # the volume is lit by the lights (else by ``ambient``)
        "ambient": 1.0,          # the volume's lighting factor when it is not lit
        "in_scatter": None,      # scattering.InScatter: samples are ScatterSample records
        "ray_local": None,       # (o, w) of the wavefront in the unit cube (isosurfaces)
        "count_fetches": False,  # diagnostics: count the volume fetches per ray
        "clip": (),              # the clip planes in the unit cube, (n, c): keep n . x + c >= 0
    }
    __slots__ = tuple(FIELDS)

    def __init__(self, **fields):
        unknown = set(fields) - set(self.FIELDS)
        if unknown:
            raise TypeError(f"Wavefront: unknown fields {sorted(unknown)}")
        for name, default in self.FIELDS.items():
            object.__setattr__(self, name, fields.get(name, default))

    def __setattr__(self, name, value):
        raise AttributeError(f"Wavefront.{name}: a wavefront is read-only; use replace()")

    def replace(self, **fields):
        return Wavefront(**{**{k: getattr(self, k) for k in self.FIELDS}, **fields})

    def shadow(self):
        """The wavefront of shadow rays: transmittance only (no shading, jitter or count)."""
        return self.replace(jitter=False, shader=None, in_scatter=None, volume_lit=False, ambient=1.0,
                            ray_local=None, count_fetches=False)


@dr.syntax
def march(it, acc):
    """(acc, fetches): the compositor ``acc`` after the segments of the iterator ``it``.

    Software-pipelined: an iteration fetches the next segment end and composites the
    segment fetched one iteration before, so that the table lookup does not wait for the
    fetch's memory reads.  Same segments, same order, same early-termination cut as
    compositing each segment as soon as it is known.
    """
    ert = it.wf.ert
    active = mi.Bool(it.ray.active)
    st, acc, fetches = it.start(acc)
    marching = active & it.going(st) & (acc.T >= ert)
    pending = mi.Bool(False)              # st holds a segment not composited yet
    while dr.hint(marching, label="preint_march"):
        nxt, skip = it.advance(st)
        if dr.hint(it.wf.count_fetches, mode="scalar"):
            fetches += it.fetch_count(st)
        if pending & it.owns(st):
            acc = it.add(acc, st)
        pending = ~skip                   # a jump leaves no segment behind
        st = nxt
        marching &= it.going(st) & (acc.T >= ert)
    if active & pending & (acc.T >= ert) & it.owns(st):
        acc = it.add(acc, st)
    acc, fetches = it.finish(st, acc, fetches)
    return acc, dr.select(active, fetches, 0)


def composite(cls, wf, o, w, t0, t1, active, u, acc=None, window=None, T_in=None):
    """(acc, fetches) along o + t w over [t0, t1] (unit cube) with the wavefront's segments;
    ``acc``: the compositor to use (a fresh primal one by default); ``window``: a brick's
    (``SegmentRay``); ``T_in``: a brick's rays' transmittance at its front, the running
    product of the bricks before it, which the primal compositor starts from -- so that T,
    and early termination's cut, are the very floats of one process's march."""
    it = wf.segments(cls, wf, SegmentRay(o, w, t0, t1, active, u, window))
    if acc is None:
        acc = Composite(T=None if T_in is None else mi.Float(T_in))
    return march(it, acc)


def transmittance(cls, wf, vol, o, d, dist, active):
    """The volume's transmittance along world segments o + t d, t in [0, dist]: the march
    in the wavefront's shadow form (its colour is not used)."""
    o_l, w_l, t0, t1, _, inside = box_segment(vol, mi.Ray3f(o, d), active, dist, wf.clip)
    acc, _ = composite(cls, wf.shadow(), o_l, w_l, t0, t1, inside, mi.Float(1.0))
    return dr.select(inside, acc.T, 1.0)
