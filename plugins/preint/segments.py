"""Where segments begin and end along a ray: the segment kinds, one class each.

A kind is an iterator over one wavefront's segments -- pbrt-v4's majorant iterator
flattened for SIMD lanes: every lane holds its own state (a ``DRJIT_STRUCT``), and the one
march (``march.py``) asks it, per iteration, for the next segment end while it composites
the pending segment.  The protocol:

* ``start(acc)``: (state, acc, fetches) at the ray's entry (a first, partial segment may
  already be composited);
* ``more(state)``: whether the march goes on from this state;
* ``advance(state)``: (the next state, skip): the next segment end and its sample fetched;
  ``skip`` when the step jumped over empty space (it leaves no segment behind);
* ``add(acc, state)``: the state's pending segment composited (its (C, alpha) through the
  classifier);
* ``finish(state, acc, fetches)``: what follows the loop (a last, partial segment).

``SEGMENTS`` maps each kind's name to its class: a new kind is one class and an entry.
"""
import copy

import drjit as dr
import mitsuba as mi

from .cubic import restrict


#: Within this much of a face (texel-centre units) a point counts as on it: the next face
#: is then the one after, so a step always advances by nearly a whole cell or a piece.
FACE_EPS = 1e-4


class SegmentRay:
    """The part of a wavefront's rays inside the volume's box, in its unit cube: o + t w for
    t in [t0, t1] where ``active``; ``u``: the jitter offsets (1 without jitter).

    A brick's rays (``distributed.py``) also carry ``window`` (w0, w1), the ray's interval in
    the brick's box (cell pieces: its dual-grid box): the march composites the segments at t
    in [w0, w1) -- their front, a cell piece's midpoint (``Segments.owns``) -- and no others,
    so that each segment of the whole ray is composited by exactly one brick, as it begins
    and ends in one process."""

    def __init__(self, o, w, t0, t1, active, u, window=None):
        self.o, self.w, self.t0, self.t1, self.active, self.u = o, w, t0, t1, active, u
        self.window = window

    def at(self, t):
        return self.o + t * self.w

    def owns(self, t):
        """Is a segment at t (``Segments.owns``) this ray's to composite (always, without a window)?"""
        if self.window is None:
            return mi.Bool(True)
        return (t >= self.window[0]) & (t < self.window[1])

    def before_end(self, t):
        """Can a segment with front t still be this ray's (a brick's: before its window ends)?"""
        return mi.Bool(True) if self.window is None else t < self.window[1]

    def late(self):
        """Does the window begin after the ray's entry (a brick behind the first)?"""
        return mi.Bool(False) if self.window is None else self.window[0] > self.t0


#: 2-point Gauss-Legendre nodes on [0, 1]
_GL2 = (0.5 - 0.5 / 3 ** 0.5, 0.5 + 0.5 / 3 ** 0.5)


def gradient_opacity(cls, ray, t_f, t_b, dt):
    """The segment's length scaled by the medium's gradient opacity f, its mean over the
    segment by 2-point Gauss-Legendre: kappa scaled by a constant f on a segment on which s
    is linear is the same segment f times as long (int f kappa c e^{-int f kappa} over t is
    that integral over t' = f t), so every mode, table or exact, takes it as a length.  The
    nodes lie inside the segment: at its ends -- a cell face, for cells and cubic pieces --
    the trilinear gradient jumps, and a fetch there reads either side (first-order error,
    measured).  ``dt`` None (a whole segment) is d.  Unchanged without a gradient opacity."""
    vol = cls.medium
    if not getattr(vol, "gradient_opacity_on", False):
        return dt
    g = [vol.gradient_factor(ray.at(dr.lerp(t_f, t_b, u))) for u in _GL2]
    return 0.5 * (g[0] + g[1]) * (cls.d if dt is None else dt)


class SampledState:
    """A march state between sampled segment ends: the front (s_f at t) and the pending
    segment's front (s_p at t_p)."""
    DRJIT_STRUCT = {"t": mi.Float, "s_f": object, "t_p": mi.Float, "s_p": object}

    def __init__(self, t=None, s_f=None, t_p=None, s_p=None):
        self.t, self.s_f, self.t_p, self.s_p = t, s_f, t_p, s_p


class EvenState(SampledState):
    """SampledState with ``i``, the index of the segment whose front is t."""
    DRJIT_STRUCT = dict(SampledState.DRJIT_STRUCT, i=mi.UInt32)

    def __init__(self, t=None, s_f=None, t_p=None, s_p=None, i=None):
        SampledState.__init__(self, t, s_f, t_p, s_p)
        self.i = i


class Segments:
    """What a kind says of itself (class attributes), for the checks made before a render."""
    jitters = False          # the first segment can be jittered
    lit = True               # lighting, isosurfaces and scattering work with it
    differentiable = True    # the derivative passes replay it
    cubic = False            # pieces of the cells' cubic s(t): tables for its parts
    dual = False             # pieces end at the dual grid's faces (a brick owns dual cells)

    @staticmethod
    def parts(cubic_parts):
        """Parts a step's segment is integrated as (the tables hold one part)."""
        return 1

    def more(self, st):
        """The march goes on while the front lies before the ray's end."""
        return st.t < self.ray.t1

    def fetch_count(self, st):
        """The volume fetches of an iteration of the march (diagnostics)."""
        return 1

    def going(self, st):
        """The march goes on: the front before the ray's end and the window's."""
        return self.more(st) & self.ray.before_end(st.t)

    def owns(self, st):
        """Is the pending segment [t_p, t] this ray's to composite?  Its front in the window;
        a cell piece's midpoint (the window's ends are dual faces, which pieces do not
        straddle: the midpoint is far from them, where a front can sit on one -- the middle
        of a cell split in two lies on the brick's face -- and two bricks' rounding of it
        differ)."""
        return self.ray.owns(0.5 * (st.t_p + st.t) if self.dual else st.t_p)

    def lead_in(self):
        """Where a brick's cell pieces start: the last face at least one texel (along the
        ray's fastest axis) before its window.  ``next_piece`` finds each cell's far face
        afresh from the position, so two marches that land on one face go on with the same
        floats; the face the window begins at may be one that one process's march merged
        into another (``FACE_EPS``: a ray grazing an edge) or a cell it split elsewhere, but
        a march begun a texel earlier has landed where that march does -- a face it lands
        on too -- before the window (the pieces before it are not composited)."""
        t = mi.Float(self.ray.t0)
        if self.ray.window is None:
            return t
        texel = dr.rcp(dr.max(dr.abs(self.dda[1])))
        return dr.select(self.ray.late(), self.face_before(self.ray.window[0] - texel), t)

    def face_before(self, t):
        """The last dual-grid face the ray crosses at or before t (or its entry)."""
        x0, wn, forward, backward, inv_wn = self.dda
        x = dr.fma(wn, t, x0)
        face = dr.select(forward, dr.floor(x), dr.ceil(x))
        t_face = dr.select(forward | backward, (face - x0) * inv_wn, -dr.inf)
        return dr.minimum(dr.maximum(dr.max(t_face), self.ray.t0), t)

    def finish(self, st, acc, fetches):
        """Nothing follows the loop (even segments: a last, partial one)."""
        return acc, fetches

    def walk_cells(self):
        """The DDA over the dual grid's cells and the ray in macro-grid coordinates, for the
        kinds whose pieces end at the cells' faces."""
        self.dda = dual_grid_ray(self.cls.medium, self.ray.o, self.ray.w)
        self.ray_g = self.grid.ray(self.ray.o, self.ray.w) if self.grid is not None else None


class SampledSegments(Segments):
    """What the kinds that sample the classifier at segment ends share: the pending segment
    [s_p, s_f], composited with its recomputation for a derivative pass."""
    #: the segments between samples are whole (length d: the tables' own, no rescaling)
    whole = False

    def __init__(self, cls, wf, ray):
        self.cls, self.wf, self.ray = cls, wf, ray
        self.d, self.grid = cls.d, wf.grid

    def fetch(self, t):
        return self.cls.fetch(self.wf, self.ray.at(t), t)

    @staticmethod
    def first(t, s_f):
        """(t, s_f, t_p, s_p): a state at the front t whose sample is s_f, nothing pending."""
        s_p = copy.copy(s_f) if isinstance(s_f, tuple) or hasattr(s_f, "DRJIT_STRUCT") else type(s_f)(s_f)
        return t, s_f, mi.Float(t), s_p

    def add(self, acc, st):
        return self.composite(acc, st.s_p, st.t_p, st.s_f, st.t, None if self.whole else st.t - st.t_p)

    def composite(self, acc, s_f, t_f, s_b, t_b, dt):
        """acc with the segment [s_f at t_f, s_b at t_b] of length dt (None: a whole one)."""
        cls, wf, ray = self.cls, self.wf, self.ray
        dt = gradient_opacity(cls, ray, t_f, t_b, dt)
        C_i, alpha_i = cls.segment(s_f, s_b, dt, wf)
        return acc.add(C_i, alpha_i, lambda: cls.segment(cls.again(s_f, ray.at(t_f)), cls.again(s_b, ray.at(t_b)),
                                                         dt, wf))


class EvenSegments(SampledSegments):
    """Segments of length d from the ray's entry: lambda_0 = t0, lambda_k = t0 + (k + u - 1) d
    (u = 1 without jitter).  Whole segments run in the loop (tables hold exactly them); a
    jittered ray's first segment and every ray's last one are partial and rescaled.  With
    a macro grid, a front sample in an empty cell jumps to the last sample position inside
    the largest empty cube of cells that starts there and grows the ray's way
    (``MacroGrid.cell``), so every sample taken lies where it would lie without skipping,
    only zeros are skipped, and a run of empty space costs one iteration or a few."""
    name = "even"
    whole = True
    jitters = True

    def __init__(self, cls, wf, ray):
        SampledSegments.__init__(self, cls, wf, ray)
        if self.grid is not None:
            self.ray_g = self.grid.ray(ray.o, ray.w)
            self.inv_d = 1.0 / self.d
            self.k_off = 1.0 - ray.u - ray.t0 * self.inv_d      # lambda_k <= t  <=>  k <= t / d + k_off

    def lam(self, k):
        return self.ray.t0 + (mi.Float(k) + self.ray.u - 1.0) * self.d     # no drift from t += d

    def first_index(self, w0):
        """The first k >= 1 with lambda_k >= w0 (a window's first front): the estimate
        corrected by the same lambda_k the march compares, so that bricks agree."""
        k_f = dr.maximum(dr.ceil((w0 - self.ray.t0) / self.d + 1.0 - self.ray.u), 1.0)
        k = mi.UInt32(dr.minimum(k_f, float(1 << 30)))
        k = dr.select(self.lam(k) < w0, k + 1, k)
        return dr.select((k > 1) & (self.lam(k - 1) >= w0), k - 1, k)

    @dr.syntax
    def start(self, acc):
        ray, d = self.ray, self.d
        t0, t1 = ray.t0, ray.t1
        i = mi.UInt32(0)
        t = mi.Float(t0)
        late = ray.late()
        if dr.hint(ray.window is not None, mode="scalar"):     # a brick behind the first
            k = self.first_index(ray.window[0])
            t = dr.select(late, self.lam(k), t)
            i = dr.select(late, k, i)
        s_f = self.fetch(t)
        fetches = mi.UInt32(1)
        if dr.hint(self.wf.jitter, mode="scalar"):   # first, partial segment [t0, t0 + u d]
            t_b = dr.minimum(t0 + ray.u * d, t1)
            s_b = self.fetch(t_b)
            if ray.active & ~late & ray.owns(t0):
                acc = self.composite(acc, s_f, t0, s_b, t_b, t_b - t0)
            if ~late:
                t, s_f, i = t_b, s_b, mi.UInt32(1)
            fetches = mi.UInt32(2)
        return EvenState(*self.first(t, s_f), i=i), acc, fetches

    def more(self, st):
        return self.lam(st.i + 1) <= self.ray.t1

    def advance(self, st):
        t_next = self.lam(st.i + 1)
        i_next = st.i + 1
        skip = mi.Bool(False)
        if self.grid is not None:
            empty, t_exit = self.grid.cell(self.ray_g, st.t)
            # the last sample inside: the largest k with lambda_k <= t_exit (not past the
            # ray's end: a nearly parallel ray's t_exit can be ~1e30, whose k would
            # overflow the UInt32 index into a wild read)
            i_skip_f = dr.floor(dr.fma(dr.minimum(t_exit, self.ray.t1), self.inv_d, self.k_off))
            skip = empty & (i_skip_f > mi.Float(st.i))
            i_skip = mi.UInt32(dr.maximum(i_skip_f, 0.0))
            t_next = dr.select(skip, self.lam(i_skip), t_next)
            i_next = dr.select(skip, i_skip, i_next)
        return EvenState(t_next, self.fetch(t_next), st.t, st.s_f, i=i_next), skip

    @dr.syntax
    def finish(self, st, acc, fetches):
        ray = self.ray
        last = ray.active & (st.t < ray.t1) & (acc.T >= self.wf.ert) & ray.owns(st.t)  # [t, t1]
        if last:
            s_b = self.fetch(ray.t1)
            fetches += 1
            acc = self.composite(acc, st.s_f, st.t, s_b, ray.t1, ray.t1 - st.t)
        return acc, fetches


def dual_grid_ray(vol, o, w):
    """(x0, wn, forward, backward, 1 / wn): the ray o + t w in texel-centre coordinates
    x = p n - 1/2 (voxel centres at integers, the dual grid's faces at integer planes)."""
    nz, ny, nx = vol.shape
    x0 = dr.fma(o, mi.Vector3f(nx, ny, nz), -0.5)
    wn = w * mi.Vector3f(nx, ny, nz)
    forward, backward = wn > 0.0, wn < 0.0
    return x0, wn, forward, backward, dr.select(forward | backward, dr.rcp(wn), 0.0)


def next_piece(dda, t, t1, d, grid, ray_g):
    """(t_next, skip): the end of the piece that starts at t -- the cell's far face (found
    afresh from the position, so nothing drifts), or an equal part of a cell longer than
    d -- or, with a macro grid, the far side of the empty cube around the piece."""
    x0, wn, forward, backward, inv_wn = dda
    x = dr.fma(wn, t, x0)
    face = dr.select(forward, dr.floor(x + FACE_EPS) + 1.0, dr.ceil(x - FACE_EPS) - 1.0)
    t_face = dr.select(forward | backward, (face - x0) * inv_wn, dr.inf)
    t_exit = dr.minimum(dr.min(t_face), t1)                    # this cell's far face
    pieces = dr.maximum(dr.ceil((t_exit - t) / d - 1e-4), 1.0)
    t_next = dr.select(pieces > 1.0, t + (t_exit - t) / pieces, t_exit)
    t_next = dr.maximum(t_next, dr.fma(dr.abs(t), 1e-6, t))    # float safety: always advance
    skip = mi.Bool(False)
    if grid is not None:
        empty, t_far = grid.cell(ray_g, 0.5 * (t + t_exit))
        skip = empty & (t_far > t)
        t_next = dr.select(skip, dr.minimum(dr.maximum(t_far, t_next), t1), t_next)
    return t_next, skip


class CellSegments(SampledSegments):
    """Segments that end where the ray crosses a face of the dual grid (texel-centre
    coordinates x = p n - 1/2, voxel centres at integers): the trilinear scalar is a cubic
    in t inside each cell and kinks at its faces, so no segment straddles a kink; a cell
    piece longer than d splits into equal pieces, so none exceeds d.  Segments are shorter
    than d: the tables are rescaled to their length (exact for the integral-function modes).
    With a macro grid, a piece whose midpoint lies in an empty cell jumps to the far side of
    the largest empty cube there (macro cells are bounded by dual faces, so the piece and
    the jump lie inside it)."""
    name = "cells"
    dual = True

    def __init__(self, cls, wf, ray):
        SampledSegments.__init__(self, cls, wf, ray)
        self.walk_cells()

    def start(self, acc):
        t = self.lead_in()
        return SampledState(*self.first(t, self.fetch(t))), acc, mi.UInt32(1)

    def advance(self, st):
        t_next, skip = next_piece(self.dda, st.t, self.ray.t1, self.d, self.grid, self.ray_g)
        return SampledState(t_next, self.fetch(t_next), st.t, st.s_f), skip


class CubicState:
    """A march state of cubic pieces: the front t, the pending piece's cubic and length."""
    DRJIT_STRUCT = {"t": mi.Float, "cubic": object, "dt_p": mi.Float}

    def __init__(self, t=None, cubic=None, dt_p=None):
        self.t, self.cubic, self.dt_p = t, cubic, dt_p

    @property
    def t_p(self):
        """The pending piece's front."""
        return self.t - self.dt_p


class CutCubicState(CubicState):
    """CubicState of a piece cut at its control-point crossings: the pending part is
    [u_a, u_b] of the pending piece (u_b = 1: its last), in the TF's interval j, whose ends
    lie at x_j, x_j1 (read by the cut: the part's lookup reads only their values)."""
    DRJIT_STRUCT = dict(CubicState.DRJIT_STRUCT, u_a=mi.Float, u_b=mi.Float, j=mi.UInt32, x_j=mi.Float, x_j1=mi.Float)

    def __init__(self, t=None, cubic=None, dt_p=None, u_a=None, u_b=None, j=None, x_j=None, x_j1=None):
        CubicState.__init__(self, t, cubic, dt_p)
        self.u_a, self.u_b, self.j, self.x_j, self.x_j1 = u_a, u_b, j, x_j, x_j1


class CubicSegments(Segments):
    """The pieces of ``CellSegments``, each from the exact s(t) inside its cell: a cubic in
    t fixed by the cell's 8 voxels, whose one fetch (``eval_fetch``, the texels one
    trilinear lookup reads) at the piece's midpoint gives its coefficients (``piece_cubic``).
    The piece is pre-integrated as ``cubic_parts`` linear parts of that cubic
    (``Classifier.piece``: table lookups, no further fetches), so a segment's linear-s
    assumption holds to second order in the part instead of the piece.  Unlit only; ``pre``
    reads the 8 voxels of its classified volume.  The tables are built for the parts,
    d = step / cubic_parts."""
    name = "cubic"
    dual = True
    lit = False              # records carry lighting from a per-sample fetch
    cubic = True

    @staticmethod
    def parts(cubic_parts):
        return cubic_parts

    def __init__(self, cls, wf, ray):
        self.cls, self.wf, self.ray = cls, wf, ray
        self.K = wf.cubic_parts
        self.d = cls.d * self.K                            # the step (the tables are for its parts)
        self.grid = wf.grid
        self.walk_cells()

    def start(self, acc):
        # the mode's cut at control points (exact TF): a blend takes the whole piece
        self.cut = None if getattr(acc, "wants_cubic", False) else self.cls.piece_cut(self.K)
        t = self.lead_in()
        return self.state(t, self.piece_cubic(t, t), mi.Float(0.0)), acc, mi.UInt32(0)

    def state(self, t, cubic, dt_p, u_a=None, whole=None):
        """The march state whose pending piece is ``cubic`` from u_a (cut where the mode cuts
        it, unless ``whole``: a jump over empty space, which is not composited)."""
        if self.cut is None:
            return CubicState(t, cubic, dt_p)
        u_a = mi.Float(0.0) if u_a is None else u_a
        u_b, j, x_j, x_j1 = self.cut(cubic, u_a)
        return CutCubicState(t, cubic, dt_p, u_a, u_b if whole is None else dr.select(whole, 1.0, u_b), j, x_j, x_j1)

    def rest(self, st):
        """Does the pending piece have a rest after its part (cut at a control point)?"""
        return False if self.cut is None else st.u_b < 1.0

    def going(self, st):
        """... or a cut piece's rest still to composite."""
        going = Segments.going(self, st)
        return going if self.cut is None else going | self.rest(st)

    def fetch_count(self, st):
        """A rest's iteration fetches nothing."""
        return 1 if self.cut is None else dr.select(self.rest(st), mi.UInt32(0), mi.UInt32(1))

    def advance(self, st):
        t_next, skip = next_piece(self.dda, st.t, self.ray.t1, self.d, self.grid, self.ray_g)
        if self.cut is None:
            return CubicState(t_next, self.piece_cubic(st.t, t_next), t_next - st.t), skip
        # a piece cut at a control point: this iteration composites its rest and fetches
        # nothing (the next piece is fetched in the next)
        rest = self.rest(st)
        fetched = (t_next, self.piece_cubic(st.t, t_next, ~rest), t_next - st.t)
        t, dt_p = dr.select(rest, st.t, fetched[0]), dr.select(rest, st.dt_p, fetched[2])
        cubic = tuple(dr.select(rest, a, b) for a, b in zip(st.cubic, fetched[1]))
        skip &= ~rest
        return self.state(t, cubic, dt_p, dr.select(rest, st.u_b, 0.0), skip), skip

    def add(self, acc, st):
        if getattr(acc, "wants_cubic", False):        # a blend mode (blend.py): s itself, exactly
            return acc.add_cubic(st.cubic, st.dt_p)
        cls, K = self.cls, self.K
        dt = gradient_opacity(cls, self.ray, st.t_p, st.t, st.dt_p)
        part = (lambda p: p) if self.cut is None else (lambda p: restrict(p, st.u_a, st.u_b))
        if self.cut is not None:
            dt = dt * (st.u_b - st.u_a)
        j = None if self.cut is None else (st.j, st.x_j, st.x_j1)
        C_i, alpha_i = cls.piece(part(st.cubic), dt, K, j)
        # a derivative pass's recomputation: the cubic fetched afresh when it depends on what
        # is differentiated (the voxels, pre's classified volume)
        again = lambda: cls.piece(part(self.piece_cubic(st.t_p, st.t) if cls.refetch else st.cubic), dt, K, j)
        return acc.add(C_i, alpha_i, again)

    def piece_cubic(self, t_a, t_b, active=True):
        """(p_0, p_1, p_2, p_3): what a sample stores (s, or pre's (kappa, kappa c)) on the
        piece [t_a, t_b] inside one cell as the cubic sum_k p_k u^k, u in [0, 1]: the
        trilinear interpolant of the cell's 8 voxels, fetched once at the piece's midpoint,
        along the line x = a + u e.  The interpolant is multilinear (no x^2 terms), so its
        Taylor expansion at a ends at the mixed third derivative."""
        x0, wn = self.dda[0], self.dda[1]
        m = 0.5 * (t_a + t_b)
        c = self.cls.corners(self.ray.at(m), active)
        a = dr.fma(wn, t_a, x0) - dr.floor(dr.fma(wn, m, x0))      # the piece's start in the cell
        e = wn * (t_b - t_a)                                        # and its extent
        # s = c0 + B x + C y + D z + E xy + F xz + G yz + H xyz; its derivatives at a
        B, C, D = c[1] - c[0], c[2] - c[0], c[4] - c[0]
        E, F, G = c[3] - c[2] - B, c[5] - c[4] - B, c[6] - c[4] - C
        H = c[7] - c[6] - c[5] + c[4] - c[3] + c[2] + B
        s_xy, s_xz, s_yz = E + H * a.z, F + H * a.y, G + H * a.x
        s_x = B + E * a.y + s_xz * a.z
        s_y = C + E * a.x + s_yz * a.z
        s_z = D + F * a.x + s_yz * a.y
        p0 = c[0] + s_x * a.x + (C + G * a.z) * a.y + D * a.z
        p1 = s_x * e.x + s_y * e.y + s_z * e.z
        p2 = s_xy * (e.x * e.y) + s_xz * (e.x * e.z) + s_yz * (e.y * e.z)
        p3 = H * (e.x * e.y * e.z)
        return p0, p1, p2, p3


#: The registry: a segment kind's name -> its class.
SEGMENTS = {kind.name: kind for kind in (EvenSegments, CellSegments, CubicSegments)}
