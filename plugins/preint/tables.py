"""Classification tables, built from a TF for one table size N (and step d where needed).

Every table samples the TF at N entries s_j = j / (N - 1) and is read with linear
interpolation between entries (``coord`` maps s to the texel coordinate), so the
renderer's TF is the piecewise-linear interpolant through those entries, and the
tables integrate exactly that interpolant.

Kinds (channels last, float32):

* ``tf``      (N, 4): [kappa, c_r, c_g, c_b]                      post, limits
* ``nosa``    (N, 4): [T, K_r, K_g, K_b], T = int kappa, K = int kappa c
* ``mean1d``  (N, 4): [A, G_r, G_g, G_b], A = int (1 - exp(-kappa d)) = s - E with
  E = int exp(-kappa d), the slides' integral of the transparency (stored as A: 1 - dE/ds
  would cancel where kappa is small), G = int c (1 - exp(-kappa d))
* ``nosa_piece``, ``mean1d_piece`` (N, 8): ``nosa`` / ``mean1d`` with their integrands
  at the entries ([kappa, kappa c] / [1 - exp(-kappa d), c (1 - exp(-kappa d))]): a cubic
  cell piece (``segments="cubic"``) reads both at each of its points in one lookup
* ``nosa2d``  (N, N, 4): the no-self-attenuation formulas tabulated for one d (the
  literature's N^2 form of ``nosa``; the integrator evaluates ``nosa`` directly).
* ``full2d``  (N, N, 4): [C_r, C_g, C_b, alpha] of a whole segment of length d.
  **Axis order: table[i_front, i_back]**, i.e. rows are s_f and columns s_b, so
  a 2-D texture over it is evaluated at (x, y) = (s_b, s_f).
* ``full2d_back`` (N, N, 8): ``full2d`` and beside it the back-weighted part of the
  segment's emission [C_b, A_b] (interpolated lighting, ``shading.py``).
* ``nosa_moment``, ``mean1d_moment`` (N, 4): the first moments int s f of ``nosa``'s and
  ``mean1d``'s integrands (the back-weighted means of lighting).
"""
from collections import OrderedDict

import numpy as np

from .errors import PreintError

#: Largest full 2-D table (final float32 bytes) built unless the caller raises it.
DEFAULT_MAX_TABLE_BYTES = 256 * 2**20
#: Largest table_size: resolves every 16-bit value (the 1-D tables are then 1 MiB).
MAX_TABLE_SIZE = 1 << 16


def coord(s, n):
    """Texel coordinate of scalar s in an N-entry table with entries at j / (N - 1)."""
    return (s * (n - 1) + 0.5) / n


def table_bytes(kind, n):
    return {"full2d": 16, "nosa2d": 16, "full2d_back": 32}.get(kind, 0) * n * n or \
        (32 if kind.endswith("_piece") else 16) * n


def under_resolution(tf, n):
    """(relative error of int kappa ds, a table size that resolves the TF) of the N-entry
    TF every mode reads against the TF itself (both piecewise linear: trapezoids are exact)."""
    exact = float(np.trapezoid(tf.extinction, tf.points)) + tf.extinction[0] * tf.points[0] \
        + tf.extinction[-1] * (1.0 - tf.points[-1])
    kappa, _ = tf.sample(n)
    sampled = float(np.trapezoid(kappa, dx=1.0 / (n - 1)))
    err = abs(sampled - exact) / exact if exact > 0 else 0.0
    spacing = float(np.diff(tf.points).min()) if len(tf.points) > 1 else 1.0
    return err, int(min(MAX_TABLE_SIZE, 2 ** np.ceil(np.log2(4.0 / max(spacing, 1e-9) + 1))))


#: The automatic table size starts here and doubles while the N-entry TF loses more than
#: AUTO_TOLERANCE of the TF's extinction integral (a narrow peak between entries).
AUTO_MIN_SIZE = 256
AUTO_TOLERANCE = 0.01


_auto_sizes = {}


def auto_size(tf, kind, max_bytes=DEFAULT_MAX_TABLE_BYTES):
    """The default table_size for ``tf``: the smallest power of two from 256 whose N-entry
    TF keeps the extinction integral to 1 %, within the memory budget of one table
    (remembered per TF content: every frame asks)."""
    key = (tf.key, kind, max_bytes)
    if key not in _auto_sizes:
        if len(_auto_sizes) > 256:
            _auto_sizes.clear()
        _auto_sizes[key] = _auto_size(tf, kind, max_bytes)
    return _auto_sizes[key]


def _auto_size(tf, kind, max_bytes):
    cap = MAX_TABLE_SIZE
    while cap > 2 and table_bytes(kind, cap) > max_bytes:
        cap //= 2
    n = min(AUTO_MIN_SIZE, cap)
    while n < cap and under_resolution(tf, n)[0] > AUTO_TOLERANCE:
        n *= 2
    err = under_resolution(tf, n)[0]
    if err > AUTO_TOLERANCE and cap < MAX_TABLE_SIZE:
        # the budget, not the TF, chose the size: say so (once per TF, kind and budget)
        import mitsuba as mi
        mi.Log(mi.LogLevel.Warn, f"max_table_mib: {max_bytes / 2**20:.2g} MiB caps the automatic table_size at {n} "
               f"entries, which lose {100 * err:.1f} % of the TF's extinction integral ({tf.source}); raise "
               f"max_table_mib, or leave the tables (tf_eval = 'exact', no table)")
    return n


# -- 1-D tables ----------------------------------------------------------------
def _prefix_trapezoid(f, ds):
    """F_j = int_0^{s_j} f for f linear between entries (exact), along axis 0."""
    out = np.zeros_like(f)
    out[1:] = np.cumsum(0.5 * (f[1:] + f[:-1]) * ds, axis=0)
    return out


def _bin_mean_kc(kappa, color):
    """Exact mean of kappa * c over each bin [s_j, s_j+1] (kappa, c both linear there)."""
    k0, k1 = kappa[:-1, None], kappa[1:, None]
    c0, c1 = color[:-1], color[1:]
    return (k0 * c0 + k1 * c1) / 3.0 + (k0 * c1 + k1 * c0) / 6.0


def tf_table(tf, n):
    kappa, color = tf.sample(n)
    return np.concatenate([kappa[:, None], color], axis=1)


def nosa_table(tf, n):
    """Integral functions T(s) = int_0^s kappa and K(s) = int_0^s kappa c."""
    kappa, color = tf.sample(n)
    ds = 1.0 / (n - 1)
    T = _prefix_trapezoid(kappa, ds)
    K = np.zeros((n, 3))
    K[1:] = np.cumsum(_bin_mean_kc(kappa, color) * ds, axis=0)
    return np.concatenate([T[:, None], K], axis=1)


def mean1d_table(tf, n, d):
    """The slides' 1-D table: A(s) = int (1 - exp(-kappa d)), G(s) = int c (1 - exp(-kappa d))."""
    kappa, color = tf.sample(n)
    ds = 1.0 / (n - 1)
    opacity = -np.expm1(-kappa * d)
    A = _prefix_trapezoid(opacity, ds)
    G = _prefix_trapezoid(color * opacity[:, None], ds)
    return np.concatenate([A[:, None], G], axis=1)


def piece_table(kind, tf, n, d=None):
    """[F, f] (N, 8): the integral function of ``kind`` ("nosa" or "mean1d") and its
    integrand at the entries, the limit (F(s_b) - F(s_f)) / (s_b - s_f) takes as s_b -> s_f."""
    kappa, color = tf.sample(n)
    F, f = INTEGRALS[kind](tf, n, d), INTEGRANDS[kind](kappa, d)
    return np.concatenate([F, f[:, None], color * f[:, None]], axis=1)


def nosa2d_table(tf, n, d):
    """C = d (K_b - K_f) / (s_b - s_f), alpha = 1 - exp(-d (T_b - T_f) / (s_b - s_f))."""
    F = nosa_table(tf, n)
    kappa, color = tf.sample(n)
    s = np.linspace(0.0, 1.0, n)
    out = np.empty((n, n, 4), dtype=np.float32)
    for r0 in range(0, n, 256):                      # row blocks bound memory at N = 4096
        rows = slice(r0, r0 + 256)
        ds = s[None, :] - s[rows, None]
        near = np.abs(ds) < 0.5 / (n - 1)             # only the diagonal: entries are a bin apart
        inv = 1.0 / np.where(near, 1.0, ds)
        mean = (F[None, :, :] - F[rows, None, :]) * inv[..., None]
        i = np.arange(n)[rows]
        mean[near] = np.concatenate([kappa[i, None], kappa[i, None] * color[i]], axis=1)
        out[rows, :, :3] = d * mean[..., 1:]
        out[rows, :, 3] = -np.expm1(-d * mean[..., 0])
    return out


# -- full 2-D table ------------------------------------------------------------
def window_arrays(kappa, color):
    """The bins of the N-entry TF laid out for the sliding window (``window_layout``):
    kbar the bin's mean extinction, Kbar its exact mean of kappa c."""
    return window_layout(0.5 * (kappa[:-1] + kappa[1:]), _bin_mean_kc(kappa, color))


def window_layout(kbar, Kbar):
    """Bins (N - 1 of kbar, (N - 1, 3) of Kbar) laid out for the sliding window, both
    directions (s_b > s_f first, then reversed), each padded with zero bins to 2N:
    [kbar (2L), S = the prefix sums of kbar (2(L + 1)), Kbar_r, Kbar_g, Kbar_b (2L each)].
    Linear in the bins (the adjoint's tangents go through it too)."""
    nb = len(kbar)
    L = 2 * (nb + 1)

    def padded(kb, Kb):
        kp = np.zeros(L); kp[:nb] = kb
        Kp = np.zeros((L, 3)); Kp[:nb] = Kb
        return kp, Kp, np.concatenate([[0.0], np.cumsum(kp)])     # L + 1 sums

    up, down = padded(kbar, Kbar), padded(kbar[::-1], Kbar[::-1])
    return [np.concatenate([up[0], down[0]]), np.concatenate([up[2], down[2]])] + \
        [np.concatenate([up[1][:, c], down[1][:, c]]) for c in range(3)]


def window_lanes(n, d):
    """One Dr.Jit lane per (window length m, direction): (m, h = d / m, 1 / m, direction,
    offsets into the bins and into the sums)."""
    import drjit as dr
    import mitsuba as mi
    nb, L = n - 1, 2 * n
    lane = dr.arange(mi.Int32, 2 * nb)
    direction = lane // nb                          # 0: s_b > s_f, 1: s_b < s_f
    m = lane - direction * nb + 1                   # window length in bins
    return dict(m=m, h=mi.Float64(d) / mi.Float64(m), inv_m=1.0 / mi.Float64(m), direction=direction,
                off_b=direction * L, off_S=direction * (L + 1))


def window_entry(a, lanes, n):
    """(valid, entry index) of the table entry that the window starting at bin a fills."""
    import drjit as dr
    nb, m, direction = n - 1, lanes["m"], lanes["direction"]
    front = dr.select(direction == 0, a, nb - a)
    back_i = dr.select(direction == 0, a + m, nb - a - m)
    return a + m <= nb, front * n + back_i


def window_step(a, state, arrays, lanes, back=False):
    """One step of the sliding window (see full2d_table): from the state of the window
    starting at bin a + 1 (W, and for ``back`` the white and back-weighted sums) that of
    the window starting at a.  Returns (W, alpha, t_a, the new state, the table values)."""
    import drjit as dr
    import mitsuba as mi
    F64 = mi.Float64
    kb_all, S_all, K_all = arrays[0], arrays[1], arrays[2:]
    m, h, inv_m, off_b, off_S = (lanes[k] for k in ("m", "h", "inv_m", "off_b", "off_S"))

    def bin_terms(j):
        """(tau, colour C_j, white a_j, back-weighted colour and white at position 0)."""
        kb = dr.gather(F64, kb_all, off_b + j)
        tau = h * kb
        # phi = (1 - e^-tau) / tau and chi = psi / tau, by their series where they would cancel
        phi = dr.select(tau > 1e-4, (1.0 - dr.exp(-tau)) / dr.maximum(tau, 1e-4),
                        1.0 - tau * (0.5 - tau / 6.0))
        K = [dr.gather(F64, K_all[c], off_b + j) for c in range(3)]
        C = [Kc * h * phi for Kc in K]
        if not back:
            return tau, C, None, None, None
        chi = dr.select(tau > 1e-2, (1.0 - (1.0 + tau) * dr.exp(-tau)) / dr.maximum(tau * tau, 1e-4),
                        0.5 - tau * (1.0 / 3.0 - tau * (0.125 - tau / 30.0)))
        return tau, C, kb * h * phi, [Kc * h * chi * inv_m for Kc in K], kb * h * chi * inv_m

    tau_a, C_a, w_a, Cb_a, wb_a = bin_terms(a)
    _, C_end, w_end, Cb0_end, wb0_end = bin_terms(a + m)
    S_end = dr.gather(F64, S_all, off_S + a + m)
    S_next = dr.gather(F64, S_all, off_S + a + 1)
    tau = h * (S_end - dr.gather(F64, S_all, off_S + a))    # the window's optical depth
    alpha = dr.select(tau > 1e-4, 1.0 - dr.exp(-tau), tau * (1.0 - tau * (0.5 - tau / 6.0)))
    keep = dr.exp(-h * (S_end - S_next))        # transmittance of the bins a+1 .. a+m-1
    t_a = dr.exp(-tau_a)
    W = [C_a[c] + t_a * (state[c] - C_end[c] * keep) for c in range(3)]
    new = list(W)
    values = W + [alpha]
    if back:
        Wa = w_a + t_a * (state[3] - w_end * keep)
        # the bin leaving the window sat at position m - 1
        B = [Cb_a[c] + t_a * (state[4 + c] - ((1.0 - inv_m) * C_end[c] + Cb0_end[c]) * keep
                              + (state[c] - C_end[c] * keep) * inv_m) for c in range(3)]
        Ba = wb_a + t_a * (state[7] - ((1.0 - inv_m) * w_end + wb0_end) * keep
                           + (state[3] - w_end * keep) * inv_m)
        new = W + [Wa] + B + [Ba]
        values = W + [alpha] + B + [Ba]
    return W, alpha, t_a, new, values


def full2d_table(tf, n, d, back=False):
    """Pre-integrated (C, alpha) for every (s_f, s_b) pair, self-attenuation included.

    A segment from entry a to entry b = a +- m crosses m bins, each of optical
    thickness h * kbar_j with h = d / m.  alpha follows from the prefix sum of
    kbar.  The colour is the front-to-back composite of the m bins; for all
    windows of one length m it obeys, from the far end of the table down,

        W(a) = C_a + t_a * (W(a + 1) - C_{a+m} * exp(-h (S_{a+m} - S_{a+1})))

    (drop the bin that leaves the window, put the new one in front): O(N^2) work,
    one Dr.Jit lane per (m, direction), N symbolic-loop iterations; alpha comes from
    the same prefix sums in the same loop.  Bins are exact in alpha and use the
    extinction-weighted mean colour inside a bin.  The loop writes the (N, N, 4) table
    interleaved, so that it leaves Dr.Jit as one array.

    ``back``: (N, N, 8), four more channels [C_b, A_b] for lighting: the same emission
    weighted by the position along the segment (0 at the front, 1 at the back), of the TF's
    colour and of white.  A bin at position k of m emits, weighted so,
    k/m C_j + cbar_j psi(tau_j) / m with psi(x) = (1 - (1 + x) e^-x) / x (exact for a
    homogeneous bin); sliding the window moves every bin one position back, which adds
    W / m:  B(a) = B0_a + t_a (B(a+1) - Bend keep + (W(a+1) - C_end keep) / m).
    C_f = C - C_b and A_f = alpha - A_b are the front-weighted parts.
    """
    import drjit as dr
    import mitsuba as mi

    kappa, color = tf.sample(n)
    nb = n - 1                                     # bins
    ch = 8 if back else 4
    F64 = mi.Float64
    arrays = [F64(a) for a in window_arrays(kappa, color)]
    lanes = window_lanes(n, d)
    out = dr.zeros(mi.Float, n * n * ch)           # float32 results, float64 sums

    def body(a, *state):
        W, alpha, _, new, values = window_step(a, state, arrays, lanes, back)
        valid, entry = window_entry(a, lanes, n)
        for c, v in enumerate(values):
            dr.scatter(out, mi.Float(v), entry * ch + c, valid)
        return (a - 1, *new)

    zeros = [dr.zeros(F64, 2 * nb) for _ in range(8 if back else 3)]
    dr.while_loop((dr.full(mi.Int32, n - 1, 2 * nb), *zeros), lambda a, *state: a >= 0, body, label="preint_table")

    # the diagonal takes its limit: alpha of kappa(s_j) over d, colour c(s_j) alpha; the
    # back-weighted parts of a homogeneous segment: c psi(kappa d), psi(kappa d)
    i = dr.arange(mi.UInt32, n)
    tau = kappa * d
    alpha = -np.expm1(-tau)
    diag = [color[:, 0] * alpha, color[:, 1] * alpha, color[:, 2] * alpha, alpha]
    if back:
        with np.errstate(divide="ignore", invalid="ignore"):
            psi = np.where(tau > 1e-2, (1.0 - (1.0 + tau) * np.exp(-tau)) / np.where(tau > 0, tau, 1.0),
                           tau * (0.5 - tau * (1.0 / 3.0 - tau * (0.125 - tau / 30.0))))
        diag += [color[:, 0] * psi, color[:, 1] * psi, color[:, 2] * psi, psi]
    for c, v in enumerate(diag):
        dr.scatter(out, mi.Float(v.astype(np.float32)), (i * (n + 1)) * ch + c)
    table = np.asarray(out).reshape(n, n, ch)      # shares Dr.Jit's buffer: read-only
    table.flags.writeable = False
    return table


def moment_table(kind, tf, n, d=None):
    """First moments of the 1-D integral functions, for lighting: (N, 4) with
    M(s) = int_0^s s' f(s') ds' of the same integrands as ``nosa`` ([kappa, kappa c]) or
    ``mean1d`` ([1 - e^-kappa d, c (1 - e^-kappa d)]), by the same rule on the same entries
    (trapezoids of s f), so that (M_b - M_f - s_f (F_b - F_f)) / (s_b - s_f)^2, the
    back-weighted mean, stays within the mean itself."""
    kappa, color = tf.sample(n)
    s = np.linspace(0.0, 1.0, n)
    f = INTEGRANDS[kind](kappa, d)
    f = np.concatenate([f[:, None], color * f[:, None]], axis=1)
    return _prefix_trapezoid(s[:, None] * f, 1.0 / (n - 1))


#: The 1-D integral functions (``nosa``: of kappa and kappa c; ``mean1d``: of the segment
#: opacity 1 - e^-kappa d and c times it) and their scalar integrands f (the colour's is c f)
INTEGRALS = {"nosa": lambda tf, n, d: nosa_table(tf, n), "mean1d": lambda tf, n, d: mean1d_table(tf, n, d)}
INTEGRANDS = {"nosa": lambda kappa, d: kappa, "mean1d": lambda kappa, d: -np.expm1(-kappa * d)}

#: Every table kind -> its builder (tf, n, d): what ``get_table`` builds and caches
BUILDERS = {
    "tf": lambda tf, n, d: tf_table(tf, n),
    "nosa": lambda tf, n, d: nosa_table(tf, n),
    "mean1d": mean1d_table,
    "nosa_piece": lambda tf, n, d: piece_table("nosa", tf, n, d),
    "mean1d_piece": lambda tf, n, d: piece_table("mean1d", tf, n, d),
    "nosa2d": nosa2d_table,
    "full2d": lambda tf, n, d: full2d_table(tf, n, d),
    "full2d_back": lambda tf, n, d: full2d_table(tf, n, d, back=True),
    "nosa_moment": lambda tf, n, d: moment_table("nosa", tf, n),
    "mean1d_moment": lambda tf, n, d: moment_table("mean1d", tf, n, d),
}
KINDS = tuple(BUILDERS)


# -- cache ---------------------------------------------------------------------
_cache = OrderedDict()
_CACHE_SIZE = 8                 # tables, and at most this many bytes of them:
_CACHE_BYTES = 512 * 2**20      # a TF sweep at 4096^2 must not keep a table per frame


def get_table(kind, tf, n, d=None, max_bytes=DEFAULT_MAX_TABLE_BYTES):
    """A cached table keyed by (kind, TF content, N, d)."""
    if kind not in KINDS:
        raise PreintError(f"unknown table kind '{kind}' (one of {', '.join(KINDS)})")
    if table_bytes(kind, n) > max_bytes:
        raise PreintError(
            f"table_size: a {kind} table of {n} x {n} entries needs "
            f"{table_bytes(kind, n) / 2**20:.0f} MiB, over the budget of {max_bytes / 2**20:.0f} MiB; "
            f"use a smaller table_size or classification 'preint_1d' / 'preint_nosa' (1-D tables)")
    key = (kind, tf.key, int(n), None if d is None else float(d))
    if key in _cache:
        _cache.move_to_end(key)
        return _cache[key]
    t = np.ascontiguousarray(BUILDERS[kind](tf, n, d), dtype=np.float32)
    _cache[key] = t
    while len(_cache) > 1 and (len(_cache) > _CACHE_SIZE
                               or sum(v.nbytes for v in _cache.values()) > _CACHE_BYTES):
        _cache.popitem(last=False)
    return t
