"""The tables against independent quadratures, and the slides' worked 1-D examples."""
import types

import mitsuba as mi
import numpy as np
import pytest

from preint import tables
from preint.classify import MODES
from preint.tf import TransferFunction

ASYM = TransferFunction([0, 0.3, 0.5, 0.7, 1], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 1, 1]],
                        [0, 5, 40, 2, 10])


def segment_quadrature(tf, n, d, s_f, s_b, m=20000):
    """(C, alpha) of one segment of the N-entry piecewise-linear TF, by the midpoint rule."""
    grid = np.linspace(0, 1, n)
    k_tab, c_tab = tf.sample(n)
    w = (np.arange(m) + 0.5) / m
    s = (1 - w) * s_f + w * s_b
    kappa = np.interp(s, grid, k_tab)
    c = np.stack([np.interp(s, grid, c_tab[:, i]) for i in range(3)], -1)
    tau = np.cumsum(kappa * d / m) - kappa * d / m / 2
    C = (kappa[:, None] * c * np.exp(-tau)[:, None] * d / m).sum(0)
    return C, 1 - np.exp(-(kappa * d / m).sum())


@pytest.mark.parametrize("pair", [(3, 50), (50, 3), (10, 11), (20, 20), (0, 63), (63, 0), (12, 40)])
def test_full2d_against_quadrature(pair):
    n, d = 64, 0.1
    tab = tables.full2d_table(ASYM, n, d)
    i_f, i_b = pair
    C, alpha = segment_quadrature(ASYM, n, d, i_f / (n - 1), i_b / (n - 1))
    np.testing.assert_allclose(tab[i_f, i_b, 3], alpha, rtol=1e-6)
    np.testing.assert_allclose(tab[i_f, i_b, :3], C, atol=5e-4)


def test_full2d_axis_order_is_front_back():
    tab = tables.full2d_table(ASYM, 64, 0.1)
    # from s = 0.05 (red, thin) to s = 0.6 (blue/yellow, dense) differs from the reverse
    C_fb, _ = segment_quadrature(ASYM, 64, 0.1, 3 / 63, 40 / 63)
    assert np.abs(tab[3, 40, :3] - tab[40, 3, :3]).max() > 0.02
    np.testing.assert_allclose(tab[3, 40, :3], C_fb, atol=5e-4)


def test_integral_functions_against_closed_form():
    n, d = 256, 0.05
    grid = np.linspace(0, 1, n)
    nosa = tables.nosa_table(ASYM, n)
    # T(s) = int_0^s kappa: trapezoid is exact for the piecewise-linear interpolant
    fine = np.linspace(0, 1, 200001)
    k_fine, c_fine = ASYM(fine)
    T_ref = np.concatenate([[0], np.cumsum(0.5 * (k_fine[1:] + k_fine[:-1]) * np.diff(fine))])
    np.testing.assert_allclose(nosa[:, 0], np.interp(grid, fine, T_ref), atol=2e-3)
    mean = tables.mean1d_table(ASYM, n, d)
    E_ref = np.concatenate([[0], np.cumsum(np.exp(-0.5 * (k_fine[1:] + k_fine[:-1]) * d) * np.diff(fine))])
    np.testing.assert_allclose(grid - mean[:, 0], np.interp(grid, fine, E_ref), atol=1e-4)  # A = s - E


def blocks_tf(transparencies, d, eps=1e-6):
    """A TF whose transparency exp(-kappa d) is constant over four blocks of s."""
    kap = [-np.log(t) / d for t in transparencies]
    pts, ext = [], []
    edges = [0.2, 0.4, 0.6, 0.8, 1.0]
    for i, k in enumerate(kap):
        lo, hi = edges[i], edges[i + 1]
        pts += [lo + (eps if i else 0.0), hi]
        ext += [k, k]
    return TransferFunction([0.0] + pts, [[1, 1, 1]] * (len(pts) + 1), [kap[0]] + ext)


def segment_alpha(mode, tf, n, d, s_f, s_b):
    """alpha of one segment through the project's own classifier (textures and all)."""
    med = types.SimpleNamespace(tf=tf, data=np.zeros((2, 2, 2), np.float32))
    cls = MODES[mode](med, n, d)
    _, alpha = cls.segment(mi.Float(s_f), mi.Float(s_b), mi.Float(d))
    return float(alpha[0])


@pytest.mark.parametrize("trans,arith,geom", [
    ((0.4, 0.6, 0.3, 0.2), 0.625, 1 - (0.4 * 0.6 * 0.3 * 0.2) ** 0.25),   # ~0.6536
    ((0.4, 0.5, 0.6, 0.4), 0.525, 1 - 0.048 ** 0.25),                     # ~0.532, not 1 - 0.048
])
def test_slides_worked_examples(trans, arith, geom):
    d, n = 1.0, 4096
    tf = blocks_tf(trans, d)
    s_f, s_b = 0.2, 1.0  # the segment crosses the four blocks equally
    a1d = segment_alpha("preint_1d", tf, n, d, s_f, s_b)
    a2d = segment_alpha("preint_nosa", tf, n, d, s_f, s_b)  # exact opacity, no table for d
    assert a1d == pytest.approx(arith, abs=2e-3)            # 1 - arithmetic mean
    assert a2d == pytest.approx(geom, abs=2e-3)             # 1 - geometric mean
    assert abs(a2d - (1 - np.prod(trans))) > 0.1             # not the product of four blocks
    # and through the full 2-D table (smaller N: the slides' "too large" 12-bit case)
    a_full = segment_alpha("preint", tf, 1024, d, s_f, s_b)
    assert a_full == pytest.approx(geom, abs=3e-3)


def test_table_cache_and_budget():
    t1 = tables.get_table("full2d", ASYM, 32, 0.1)
    assert tables.get_table("full2d", ASYM, 32, 0.1) is t1
    assert tables.get_table("full2d", ASYM, 32, 0.2) is not t1
    with pytest.raises(ValueError, match="table_size.*4096.*256 MiB.*preint_1d"):
        tables.get_table("full2d", ASYM, 4096, 0.1, max_bytes=64 * 2**20)


def test_nosa2d_table_is_the_nosa_formula():
    """The N^2 no-self-attenuation table equals the integral-function formula (and its
    opacity equals the full table's, which is exact)."""
    n, d = 64, 0.1
    t2 = tables.nosa2d_table(ASYM, n, d)
    full = tables.full2d_table(ASYM, n, d)
    np.testing.assert_allclose(t2[..., 3], full[..., 3], atol=2e-6)
    F = tables.nosa_table(ASYM, n)
    i, j = 5, 40
    np.testing.assert_allclose(t2[i, j, :3], d * (F[j, 1:] - F[i, 1:]) * (n - 1) / (j - i), rtol=1e-5)


@pytest.mark.parametrize("budget", ["pairs", "texture"])
def test_full2d_lookup_is_bilinear(budget):
    """Both storages of the 2-D table (entry pairs, or the plain texture when the copy does
    not fit the budget) read table[i_front, i_back] bilinearly, clamped outside [0, 1]."""
    n, d = 64, 0.1
    tab = tables.full2d_table(ASYM, n, d).astype(np.float64)
    med = types.SimpleNamespace(tf=ASYM, data=np.zeros((2, 2, 2), np.float32))
    max_bytes = 2 * n * n * 16 if budget == "pairs" else n * n * 16
    cls = MODES["preint"](med, n, d, max_bytes)
    assert (cls.pairs is None) == (budget == "texture")
    if cls.pairs is not None:   # 32-byte records on cache lines (Dr.Jit's own buffer)
        assert np.from_dlpack(cls.pairs).ctypes.data % 64 == 0
    rng = np.random.default_rng(3)
    s_f = np.concatenate([rng.random(500), [0, 1, 1, -0.2, 1.3, 0.5]])
    s_b = np.concatenate([rng.random(500), [1, 0, 1, 0.4, -1.0, 1.0]])
    C, alpha = cls.segment(mi.Float(s_f), mi.Float(s_b))

    def bilinear(sf, sb):
        y, x = np.clip(sf, 0, 1) * (n - 1), np.clip(sb, 0, 1) * (n - 1)
        y0, x0 = np.minimum(np.floor(y), n - 2).astype(int), np.minimum(np.floor(x), n - 2).astype(int)
        fy, fx = (y - y0)[:, None], (x - x0)[:, None]
        row = lambda yy: tab[yy, x0] * (1 - fx) + tab[yy, x0 + 1] * fx
        return row(y0) * (1 - fy) + row(y0 + 1) * fy

    ref = bilinear(s_f, s_b)
    np.testing.assert_allclose(np.array(alpha), ref[:, 3], atol=2e-6)      # n = 64: the table
    np.testing.assert_allclose(np.array(C).T, ref[:, :3], atol=2e-6)       # everywhere


@pytest.mark.parametrize("n", [2, 3, 4, 16])
def test_full2d_near_its_diagonal(n):
    """Segments less than a bin long in s: alpha exact on the N-entry TF at any N >= 2 (the
    bilinear table was 17-43 % off at N <= 4); the colour composites two pieces front to back,
    so it errs by less than alpha times the colour's variation over the segment (the
    bilinear table's colour was off by 0.37-0.51 at N <= 4)."""
    d = 0.7
    linear = TransferFunction([0, 1], [[1, 0.2, 0.1], [0.1, 0.5, 1]], [2, 30])
    rng = np.random.default_rng(5)
    for tf in (linear, ASYM):
        med = types.SimpleNamespace(tf=tf, scalar=np.zeros((2, 2, 2), np.float32))
        cls = MODES["preint"](med, n, d)
        s_f = rng.random(200)
        s_b = np.clip(s_f + (rng.random(200) - 0.5) * 1.8 / (n - 1), 0, 1)
        C, alpha = cls.segment(mi.Float(s_f), mi.Float(s_b))
        C, alpha = np.array(C).T, np.array(alpha)
        for i in range(0, 200, 7):
            C_q, a_q = segment_quadrature(tf, n, d, s_f[i], s_b[i])
            assert alpha[i] == pytest.approx(a_q, abs=2e-6), (n, i)
            grid = np.linspace(min(s_f[i], s_b[i]), max(s_f[i], s_b[i]), 201)
            c = tf.sample(n)[1]
            c_range = np.ptp([np.interp(grid, np.linspace(0, 1, n), c[:, k]) for k in range(3)], axis=1)
            assert np.all(np.abs(C[i] - C_q) <= a_q * c_range + 1e-5), (n, i, C[i], C_q, c_range)


def test_default_table_size_resolves_a_narrow_peak(tmp_path):
    """table_size by default: doubled from 256 until the N-entry TF keeps the extinction
    integral to 1 % (a peak 0.006 wide is lost between 256 entries), within the budget;
    on a ramp (s linear along the view, where pre-integration has no other error) the image
    is then much closer to the fine-step reference than at 256."""
    from helpers import ortho_z, preint_integrator, reference_image, rel_rmse, render, scene, write_tf
    pts = [0, 0.5, 0.503, 0.506, 1]
    col = [[0, 0, 0], [1, 0.6, 0.2], [1, 0.6, 0.2], [1, 0.6, 0.2], [0, 0, 0]]
    kap = [0, 0, 60, 0, 0]
    tf = TransferFunction(pts, col, kap)
    n = tables.auto_size(tf, "full2d")
    assert tables.under_resolution(tf, 256)[0] > 0.05 and tables.under_resolution(tf, n)[0] <= 0.01
    assert n <= 4096 and tables.table_bytes("full2d", n) <= tables.DEFAULT_MAX_TABLE_BYTES
    assert tables.auto_size(tf, "full2d", max_bytes=16 * 512 * 512) == 512           # the budget caps it
    assert tables.auto_size(TransferFunction([0, 1], [[1, 1, 1]] * 2, [0, 5]), "full2d") == 256
    ramp = np.broadcast_to(np.linspace(0, 1, 32, dtype=np.float32)[:, None, None], (32, 32, 32)).copy()
    np.save(tmp_path / "ramp.npy", ramp)
    path = write_tf(tmp_path / "peak.json", pts, col, kap)
    make = lambda **kw: scene(tmp_path / "ramp.npy", path, preint_integrator("preint", 2.0, ert_threshold=0.0, **kw),
                              sensor=ortho_z(4), bg=0.2)
    ref, _ = reference_image(make(), 1 / 64)
    default, coarse = render(make()), render(make(table_size=256))
    assert rel_rmse(default, ref) < 0.2 * rel_rmse(coarse, ref), (rel_rmse(default, ref), rel_rmse(coarse, ref))
    assert rel_rmse(default, ref) < 0.01
