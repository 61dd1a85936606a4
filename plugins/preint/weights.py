"""The weights of a linear part (design section 6): TF-independent, one table for every TF.

On a part of length D where kappa is linear from kappa_f to kappa_b (tau = kappa D at each
end, sigma = tau_f + tau_b, Lambda(u) = tau_f u + (tau_b - tau_f) u^2 / 2), the emission of a
colour linear in u is C = alpha (c_b + R (c_f - c_b)) with the *front weight*

    R = (1 - psi) / alpha,   psi = int_0^1 exp(-Lambda) du,   alpha = 1 - exp(-sigma / 2),

and lighting's back-weighted emission needs the second moment M = int u^2 dA / alpha
(dA = Lambda' e^-Lambda du).  Both depend on sigma and the split r = tau_f / sigma only.
``part`` reads them from one bilinear lookup over

    X = sqrt(sigma) / (1 + sqrt(sigma)),   Y = (sqrt(r + c^2) - c) / (sqrt(1 + c^2) - c),  c = 0.1,

of the residual R - (R_0(r) + R_1(r) q), q = sigma / (1 + sigma), where R_0 + R_1 sigma is the
series at sigma = 0 (likewise M): the thin limit, linear in r, is then exact whatever the
interpolation, and the residual is O(sigma^2) where thin parts crowd; Y, nearly sqrt(r),
resolves an opaque part whose front is transparent (the weight moves over r ~ 1 / sqrt(sigma))
and keeps a finite slope at r = 0, where a derivative pass differentiates it.  Measured
against float64 quadrature (513^2 entries): |dR|, |dM| <= 1.2e-6 for sigma < 1, <= 7e-6 up
to 60, <= 1.7e-5 up to 5e3.  No quadrature and one exponential per part.
"""
import hashlib
import inspect
import os

import drjit as dr
import mitsuba as mi
import numpy as np

#: Entries per axis of the weight table: 513^2 records of 4 floats (an entry and its neighbour),
#: 4 MiB on the device; built once (~1 s) and kept in the user's cache folder (``cache_path``)
WEIGHT_SIZE = 513
#: The split's coordinate Y is sqrt(r) above r ~ SPLIT_C^2 and linear in r below
SPLIT_C = 0.1
_SPLIT_K = (1.0 + SPLIT_C ** 2) ** 0.5 - SPLIT_C


def _gauss_panels():
    """Nodes and weights on [0, 1]: Gauss-Legendre on geometric panels towards u = 0, where
    exp(-Lambda) concentrates for large optical depths."""
    x, w = np.polynomial.legendre.leggauss(10)
    # the table's largest finite depth is 2.6e5: exp(-Lambda) lives on u > 1e-7 there
    edges = np.concatenate([[0.0], 2.0 ** -np.arange(22, -1, -1.0)])
    nodes, weights_ = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        nodes.append(a + (b - a) * (x + 1) / 2)
        weights_.append((b - a) / 2 * w)
    return np.concatenate(nodes), np.concatenate(weights_)


def moments(tau_f, tau_b):
    """(psi, psi_1) = int_0^1 u^k exp(-Lambda(u)) du, k = 0, 1, in float64 (numpy): the
    reference the table is built from."""
    u, w = _gauss_panels()
    tau_f, tau_b = np.asarray(tau_f, np.float64)[..., None], np.asarray(tau_b, np.float64)[..., None]
    e = np.exp(-(tau_f * u + (tau_b - tau_f) * u * u / 2)) * w
    return e.sum(-1), (e * u).sum(-1)


def weights(tau_f, tau_b):
    """(R, M) = ((1 - psi) / alpha, int u^2 dA / alpha) of a part with end depths tau_f, tau_b
    (numpy, float64; M from int u^2 Lambda' e^-Lambda = 2 psi_1 - zeta)."""
    tau_f, tau_b = np.broadcast_arrays(np.asarray(tau_f, np.float64), np.asarray(tau_b, np.float64))
    sigma = tau_f + tau_b
    psi, psi1 = moments(tau_f, tau_b)
    alpha = -np.expm1(-sigma / 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        R, M = (1 - psi) / alpha, (2 * psi1 - (1 - alpha)) / alpha
    small = sigma < 1e-6          # the series' first two terms (their error is ~sigma^2)
    r = np.where(sigma > 0, tau_f / np.maximum(sigma, 1e-300), 0.5)
    R0, M0 = series(r, sigma / (1 + sigma))
    R, M = np.where(small, R0, R), np.where(small, M0, M)
    return np.clip(R, 0, 1), np.clip(M, 0, 1)


def series(r, q):
    """(R_0 + R_1 q, M_0 + M_1 q): the weights' series at sigma = 0 to first order, with q
    standing for sigma (q = sigma / (1 + sigma) keeps it bounded; the table holds the rest).
    From 1 - psi = sigma I_1 - sigma^2 I_2 / 2 + ..., I_n = int lambda^n, lambda = Lambda / sigma
    = r u + b u^2, b = (1 - 2 r) / 2; and int u^2 Lambda' (1 - Lambda) = sigma (1/4 - r/6) - sigma^2 J."""
    b = 0.5 - r
    I2 = r * r / 3.0 + r * b / 2.0 + b * b / 5.0
    J = r * r / 4.0 + 0.6 * r * b + b * b / 3.0
    R0, M0 = (1.0 + r) / 3.0, 0.5 - r / 3.0
    return R0 + ((1.0 + r) / 12.0 - I2) * q, M0 + (M0 / 4.0 - 2.0 * J) * q


_weight_table = None


def table_values(G=WEIGHT_SIZE):
    """(G, G, 2) float32: the residuals [R, M] - series, rows X (sigma), columns Y (r);
    row X = 1 is the opaque part (R = 1, M = 0: all the emission at its front)."""
    g = np.linspace(0.0, 1.0, G)
    X, Y = np.meshgrid(g, g, indexing="ij")
    sigma = np.full_like(X, np.inf)
    sigma[X < 1] = (X[X < 1] / (1 - X[X < 1])) ** 2
    r = np.clip((Y * _SPLIT_K + SPLIT_C) ** 2 - SPLIT_C ** 2, 0.0, 1.0)
    finite = np.isfinite(sigma)
    s = np.where(finite, np.maximum(sigma, 1e-9), 1.0)   # sigma = 0: the limit along r
    R, M = np.empty_like(s), np.empty_like(s)
    for i in range(0, G, 32):                      # row blocks: the quadrature holds 230 nodes a value
        R[i:i + 32], M[i:i + 32] = weights(r[i:i + 32] * s[i:i + 32], (1 - r[i:i + 32]) * s[i:i + 32])
    R, M = np.where(finite, R, 1.0), np.where(finite, M, 0.0)
    R0, M0 = series(r, np.where(finite, s / (1 + s), 1.0))
    return np.stack([R - R0, M - M0], axis=-1).astype(np.float32)


def cache_path():
    """Where the table is kept between processes: the user's cache folder ($XDG_CACHE_HOME or
    ~/.cache), named by a hash of the code that builds it (a changed build is a new file)."""
    code = "".join(inspect.getsource(f) for f in (_gauss_panels, moments, weights, series, table_values))
    key = hashlib.sha1(f"{WEIGHT_SIZE} {SPLIT_C} {code}".encode()).hexdigest()[:16]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mitsuba-preint", f"weights-{key}.npy")


def cached_table_values():
    """``table_values()``, read from ``cache_path()`` when a valid copy is there (its build
    takes ~1 s, a read ~2 ms), else built and written there atomically (where it can be: a
    read-only home only costs the build)."""
    path = cache_path()
    try:
        t = np.load(path, allow_pickle=False)
        if t.shape == (WEIGHT_SIZE, WEIGHT_SIZE, 2) and t.dtype == np.float32 and np.isfinite(t).all():
            return t
    except (OSError, ValueError, EOFError):
        pass
    t = table_values()
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            np.save(f, t)
        os.replace(tmp, path)
    except OSError:
        pass
    return t


def weight_table():
    """The residual table as records of 4 floats, [R, M] at (X, Y) then at (X, Y + 1) (clamped):
    a bilinear lookup is two packet gathers (on first use: from the cache, or built)."""
    global _weight_table
    if _weight_table is None:
        t = cached_table_values()
        pairs = np.concatenate([t, t[:, np.minimum(np.arange(t.shape[1]) + 1, t.shape[1] - 1)]], axis=-1)
        _weight_table = mi.Float(np.ascontiguousarray(pairs).ravel())
        dr.make_opaque(_weight_table)
    return _weight_table


def lookup(X, Y):
    """(R - series, M - series) at table coordinates X, Y in [0, 1] (bilinear, clamped)."""
    G = WEIGHT_SIZE
    x, y = dr.clip(Y, 0.0, 1.0) * (G - 1), dr.clip(X, 0.0, 1.0) * (G - 1)
    x0, y0 = dr.minimum(dr.floor(x), G - 2), dr.minimum(dr.floor(y), G - 2)
    fx, fy = x - x0, y - y0
    j = mi.UInt32(dr.fma(y0, G, x0))
    lo = dr.gather(mi.ArrayXf, weight_table(), j, shape=(4, dr.width(j)))          # row y0
    hi = dr.gather(mi.ArrayXf, weight_table(), j + G, shape=(4, dr.width(j)))      # row y0 + 1
    return [dr.lerp(dr.lerp(lo[k], lo[k + 2], fx), dr.lerp(hi[k], hi[k + 2], fx), fy) for k in range(2)]


def one_minus_exp(x):
    """1 - exp(-x) for x >= 0 without float32's cancellation at small x (series below 0.1,
    truncated at x^5 / 720 relative: 1e-8; above, 1 - exp(-x) loses at most 6e-7)."""
    series_ = x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0)))))
    return dr.select(x < 0.1, series_, 1.0 - dr.exp(-x))


def part_alpha(kappa_f, kappa_b, D):
    """alpha of a part of length D with kappa linear from kappa_f to kappa_b (``part``'s own)."""
    return one_minus_exp(0.5 * (kappa_f * D + kappa_b * D))


def part(kappa_f, kappa_b, D):
    """(alpha, zeta, R, M) of a part of length D with kappa linear from kappa_f to kappa_b."""
    tau_f, tau_b = kappa_f * D, kappa_b * D
    sigma = tau_f + tau_b
    alpha = part_alpha(kappa_f, kappa_b, D)
    # (sigma clamped: sqrt's derivative is infinite at 0, and an empty part's tangent must stay 0)
    # (r not clipped: tau_f >= 0 keeps it in [0, 1], and a clip at r = 0 would drop the
    # derivative of a part whose front is transparent)
    r = dr.select(sigma > 0.0, tau_f / dr.maximum(sigma, 1e-30), 0.5)
    root = dr.sqrt(dr.maximum(sigma, 1e-20))
    X = 1.0 - dr.rcp(1.0 + root)
    Y = (dr.sqrt(r + SPLIT_C ** 2) - SPLIT_C) * (1.0 / _SPLIT_K)
    w = lookup(X, Y)
    R0, M0 = series(r, 1.0 - dr.rcp(1.0 + sigma))
    return alpha, 1.0 - alpha, dr.clip(R0 + w[0], 0.0, 1.0), dr.clip(M0 + w[1], 0.0, 1.0)


def full_part(f, b, D):
    """(C, alpha) of one linear part, self-attenuating (full pre-integration)."""
    alpha, _, R, _ = part(f[0], b[0], D)
    return alpha * (b[1] + R * (f[1] - b[1])), alpha
