"""The exact piecewise-linear TF (issue 24, exact.py): the TF-independent weights against
quadrature, each mode's exact segment against its own definition integrated in float64,
cubic cell pieces against a fine quadrature of the cubic, rendered images against a 1-D
closed form, TF edits that build no table, gradients against finite differences."""
import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import test_gradients as grad
from helpers import MODES, UNIT_CUBE, ortho_z, perspective, preint_integrator, render, rel_rmse, scene, write_tf
from preint import exact, exact_piece, tables, weights
from preint.tf import TransferFunction

RNG = np.random.default_rng(11)


def peaks_tf(centres=(0.2371, 0.4183, 0.4229, 0.6617), width=0.0043, kappa=55.0):
    """Narrow hat peaks at positions off any power-of-two grid, zero between them."""
    pts, col, ext = [0.0], [[0, 0, 0]], [0.0]
    for i, c in enumerate(centres):
        pts += [c - width / 2, c, c + width / 2]
        col += [[0.1, 0.1, 0.1], [1.0, 0.3 + 0.2 * i, 0.1], [0.1, 0.1, 0.1]]
        ext += [0.0, kappa, 0.0]
    pts += [1.0]
    col += [[0, 0, 0]]
    ext += [0.0]
    return TransferFunction(pts, col, ext)


# -- references, float64 (numpy), independent of exact.py ----------------------------------
def fine(u_count=400001):
    return np.linspace(0.0, 1.0, u_count)


def composite_ref(s_of_u, tf, D):
    """(C, alpha) of a segment with s(u) over length D, by fine trapezoids of the model."""
    u = fine()
    k, c = tf(s_of_u(u))
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.diff(u))]) * D
    C = np.trapezoid((k * np.exp(-tau))[:, None] * c, u, axis=0) * D
    return C, 1.0 - np.exp(-tau[-1])


def means_ref(s_f, s_b, tf, f):
    """The mean over s in [s_f, s_b] of the integrand f(kappa, c) (-> 4 channels)."""
    s = np.linspace(s_f, s_b, 400001)
    k, c = tf(s)
    return np.trapezoid(f(k, c), s, axis=0) / (s_b - s_f)


def device(*xs):
    return [mi.Float(np.asarray(x, np.float32)) for x in xs]


# -- the TF-independent weights -------------------------------------------------------------
def test_psi_has_its_closed_forms():
    """tau_f = tau_b = tau gives psi = (1 - e^-tau) / tau; tau_f = 0 gives psi = sqrt(pi / 2 tau_b)
    erf(sqrt(tau_b / 2)) (a Gaussian integral)."""
    from math import erf, pi, sqrt
    for tau in (1e-3, 0.3, 2.0, 17.0, 300.0):
        psi, _ = weights.moments(tau, tau)
        assert abs(psi - (-np.expm1(-tau)) / tau) <= 1e-12 * max(1.0, 1.0 / tau)
        psi0, _ = weights.moments(0.0, tau)
        assert abs(psi0 - sqrt(pi / (2 * tau)) * erf(sqrt(tau / 2))) <= 1e-12


@pytest.mark.parametrize("lo, hi", [(1e-6, 1e-2), (1e-2, 1.0), (1.0, 4.0), (4.0, 60.0), (60.0, 5e3)])
def test_part_weights_match_quadrature(lo, hi):
    """R = (1 - psi) / alpha and M = int u^2 dA / alpha on the device (one lookup of
    the residual table) against trapezoids of exp(-Lambda) in float64."""
    n = 400
    sigma = np.exp(RNG.uniform(np.log(lo), np.log(hi), n))
    r = np.concatenate([RNG.uniform(0, 1, n - n // 4), RNG.uniform(0, 0.01, n // 4)])
    tau_f, tau_b = (r * sigma).astype(np.float32), ((1 - r) * sigma).astype(np.float32)
    u = np.linspace(0, 1, 200001)[None, :] ** 3           # points crowd at u = 0, where e^-Lambda lives
    lam = tau_f[:, None].astype(np.float64) * u + (tau_b - tau_f)[:, None] * u * u / 2
    e = np.exp(-lam)
    psi = np.trapezoid(e, u, axis=1)
    psi1 = np.trapezoid(e * u, u, axis=1)
    s = tau_f.astype(np.float64) + tau_b
    alpha = -np.expm1(-s / 2)
    R_ref, M_ref = (1 - psi) / alpha, (2 * psi1 - (1 - alpha)) / alpha
    a, z, R, M = weights.part(*device(tau_f, tau_b), mi.Float(1.0))
    assert np.abs(np.array(a) / alpha - 1).max() < 1e-6
    assert np.abs(np.array(R) - R_ref).max() < 5e-5
    assert np.abs(np.array(M) - M_ref).max() < 5e-5


def test_weight_table_cache_is_the_build_or_is_rebuilt(tmp_path, monkeypatch):
    """The table read from the cache folder is the one built, bit for bit; a damaged or
    mis-shaped file there is rebuilt (and replaced), never used."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = weights.cache_path()
    assert path.startswith(str(tmp_path))
    built = weights.table_values()
    first = weights.cached_table_values()                  # builds and writes
    assert os.path.isfile(path) and np.array_equal(first.view(np.uint32), built.view(np.uint32))
    again = weights.cached_table_values()                  # reads
    assert np.array_equal(again.view(np.uint32), built.view(np.uint32))
    for damage in (b"not a numpy file", None):
        if damage is None:
            np.save(path, np.zeros((3, 3, 2), np.float32))
        else:
            with open(path, "wb") as f:
                f.write(damage)
        t = weights.cached_table_values()
        assert np.array_equal(t.view(np.uint32), built.view(np.uint32))
        assert np.array_equal(np.load(path).view(np.uint32), built.view(np.uint32))


# -- segments on which s is linear ---------------------------------------------------------
def linear_cases(n=64):
    s_f = RNG.uniform(0.15, 0.75, n)
    s_b = np.clip(s_f + RNG.normal(0, 0.08, n), 0.0, 1.0)
    s_b[:4] = s_f[:4]                         # flat segments
    s_b[4:8] = s_f[4:8] + 1e-6                # nearly flat, maybe across a point
    D = np.exp(RNG.uniform(np.log(0.002), np.log(0.2), n))
    return s_f, s_b, D


def test_full_segment_is_exact_across_narrow_peaks():
    """Full pre-integration of a linear-s segment through narrow peaks: the exact split at the
    control points gives the model's (C, alpha) to float32 precision, whatever the peaks' width."""
    tf = peaks_tf()
    ltf = exact.LinearTF(tf)
    s_f, s_b, D = linear_cases()
    C, alpha = exact.full(ltf, *device(s_f, s_b, D))
    C, alpha = np.array(C).T, np.array(alpha)
    for i in range(len(s_f)):
        C_ref, a_ref = composite_ref(lambda u: s_f[i] + (s_b[i] - s_f[i]) * u, tf, D[i])
        assert abs(alpha[i] - a_ref) <= 2e-5 + 1e-4 * a_ref, i
        assert np.abs(C[i] - C_ref).max() <= 2e-5 + 1e-4 * C_ref.max(), (i, C[i], C_ref)


def test_one_dimensional_modes_are_their_definitions_exactly():
    """preint_nosa: alpha = 1 - exp(-D mean kappa), C = D mean (kappa c); preint_1d: the means of
    1 - exp(-kappa D) and c (1 - exp(-kappa D)); means over [s_f, s_b] of the exact TF, and the
    back-weighted moments int u f du that lighting reads."""
    tf = peaks_tf(kappa=30.0)
    ltf = exact.LinearTF(tf)
    s_f, s_b, D = linear_cases(24)
    keep = np.abs(s_b - s_f) > 1e-3          # the reference divides by s_b - s_f
    s_f, s_b, D = s_f[keep], s_b[keep], D[keep]
    for means, f in ((exact.nosa_means, lambda k, c, d: np.concatenate([k[:, None], k[:, None] * c], 1)),
                     (exact.mean1d_means, lambda k, c, d: np.concatenate(
                         [-np.expm1(-k * d)[:, None], c * -np.expm1(-k * d)[:, None]], 1))):
        mean, back = means(ltf, *device(s_f, s_b, D))
        mean, back = np.array([np.array(m) for m in mean]).T, np.array([np.array(b) for b in back]).T
        for i in range(len(s_f)):
            ref = means_ref(s_f[i], s_b[i], tf, lambda k, c: f(k, c, D[i]))
            s = np.linspace(s_f[i], s_b[i], 400001)
            k, c = tf(s)
            w = (s - s_f[i]) / (s_b[i] - s_f[i])
            ref_b = np.trapezoid(f(k, c, D[i]) * w[:, None], w, axis=0)
            scale = np.abs(ref).max() + 1e-6
            assert np.abs(mean[i] - ref).max() <= 1e-4 * scale, (means.__name__, i, mean[i], ref)
            assert np.abs(back[i] - ref_b).max() <= 1e-4 * scale, (means.__name__, i, back[i], ref_b)


@pytest.mark.parametrize("P", [3, 4, 5, 17, 100, 373, 1000])
def test_interval_search_without_the_index(P):
    """A TF whose points are too close for the uniform index (M None) finds s's interval by
    halving steps: the interval np.searchsorted gives, ends clamped."""
    rng = np.random.default_rng(P)
    pts = np.sort(np.concatenate([[0, 1], rng.random(P - 2)]))
    ltf = exact.LinearTF(TransferFunction(pts, np.ones((P, 3)), np.ones(P)))
    ltf.M = None
    s = np.concatenate([rng.random(5000), pts, [-0.5, 1.5]]).astype(np.float32)
    ref = np.clip(np.searchsorted(pts.astype(np.float32), s, side="right") - 1, 0, P - 2)
    np.testing.assert_array_equal(np.array(ltf.interval(mi.Float(s))), ref)


def test_walk_is_bounded_by_the_crossings():
    """A segment across every control point of a 2^12-point TF is split at each (the walk's
    loop is bounded by the points the segment's range holds) and stays exact."""
    P = 4096
    pts = np.linspace(0.0, 1.0, P)
    ext = 5.0 + 4.0 * np.sin(40 * pts) ** 2
    col = np.stack([pts, 1 - pts, 0.5 + 0 * pts], 1)
    tf = TransferFunction(pts, col, ext)
    C, alpha = exact.full(exact.LinearTF(tf), *device([0.0, 1.0], [1.0, 0.013], [0.3, 0.3]))
    for i, (a, b) in enumerate(((0.0, 1.0), (1.0, 0.013))):
        C_ref, a_ref = composite_ref(lambda u: a + (b - a) * u, tf, 0.3)
        assert abs(np.array(alpha)[i] - a_ref) < 1e-5
        assert np.abs(np.array(C)[:, i] - C_ref).max() < 1e-5


# -- cubic cell pieces -----------------------------------------------------------------------
def random_cubics(n):
    p = np.stack([RNG.uniform(0.15, 0.6, n), RNG.normal(0, 0.3, n), RNG.normal(0, 0.3, n), RNG.normal(0, 0.2, n)], 1)
    p[:8, 2:] = 0.0                           # linear ones: exact
    return p


def test_cubic_pieces_are_exact_where_thin_and_keep_the_optical_depth_where_thick():
    """A cell piece cut at its cubic's extrema and control-point crossings (found on the cubic):
    the optical depth is exact (each part's kappa profile scaled to the cubic's exact mean
    s); a thin part's colour is quadrature over its exact profile, so thin pieces match the
    model to float32 precision whatever the number of parts; thick parts (optical depth over
    4: opaque) keep an exact alpha."""
    tf = peaks_tf()
    ltf = exact.LinearTF(tf)
    p = random_cubics(80)
    for D, colour in ((0.03, True), (3.0, False)):
        refs = [composite_ref(lambda u, q=q: np.polyval(q[::-1], u), tf, D) for q in p]
        C_ref, a_ref = np.array([r[0] for r in refs]), np.array([r[1] for r in refs])
        for K in (1, 8):
            C, alpha = exact.piece(ltf, tuple(device(*p.T)), mi.Float(D), K, exact.full_part, exact_piece.full_curved_part)
            C, alpha = np.array(C).T, np.array(alpha)
            assert np.abs(alpha - a_ref).max() < 5e-5, (D, K)      # float32 products over the parts
            assert np.abs(C[:8] - C_ref[:8]).max() < 2e-5 * max(1.0, C_ref[:8].max()), (D, K)   # linear s
            if colour:
                assert np.abs(C - C_ref).max() < 2e-5, (D, K)


# -- rendered images -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ramp(tmp_path_factory):
    """A field linear along z (viewed down -z, s is linear along each ray) and the peaks TF."""
    d = tmp_path_factory.mktemp("exact")
    n = 16
    z = (np.arange(n) + 0.5) / n
    vol = np.broadcast_to((0.1 + 0.8 * z)[:, None, None], (n, n, n)).astype(np.float32)
    np.save(d / "ramp.npy", vol)
    tf = peaks_tf()
    tf.save(d / "peaks.json")
    return str(d / "ramp.npy"), str(d / "peaks.json"), tf


@pytest.mark.parametrize("segments", ["even", "cells", "cubic"])
@pytest.mark.parametrize("step", [1.0, 2.7])
def test_linear_field_renders_the_closed_form_at_any_step(ramp, segments, step):
    """Along each ray s is linear (clamped at the ends): full pre-integration of the exact TF
    renders the 1-D quadrature of the model at any step; the 256-entry table misses the peaks.
    (The 1-D modes keep their own approximations inside each part: the mean transparency,
    no self-attenuation; test_one_dimensional_modes_are_their_definitions_exactly.)"""
    mode = "preint"
    vol, tf_path, tf = ramp
    bg = 0.5
    # the ray from z = 1 to 0 sees s(z) = clamp of the voxel ramp: the trilinear interpolant
    z = np.linspace(1.0, 0.0, 400001)
    s = np.interp(z, (np.arange(16) + 0.5) / 16, 0.1 + 0.8 * (np.arange(16) + 0.5) / 16)
    k, c = tf(s)
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.abs(np.diff(z)))])
    expected = np.trapezoid((k * np.exp(-tau))[:, None] * c, -z, axis=0) + np.exp(-tau[-1]) * bg
    img = render(scene(vol, tf_path, preint_integrator(mode, step, segments=segments, ert_threshold=0.0), bg=bg))
    np.testing.assert_allclose(img.reshape(-1, 3), np.broadcast_to(expected, (img.size // 3, 3)), rtol=2e-4, atol=2e-5)
    if segments == "even":
        table = render(scene(vol, tf_path, preint_integrator(mode, step, segments=segments, ert_threshold=0.0,
                                                             table_size=256), bg=bg))
        assert rel_rmse(table, np.broadcast_to(expected, table.shape)) > 1e-2


def test_defaults_are_exact_cubic_and_cells_when_lit(ramp):
    """A render that sets nothing is exact, with cubic pieces; lit, it takes cells; a
    table_size asks for the tables (and even segments, the slides' setting)."""
    vol, tf_path, _ = ramp
    sc = scene(vol, tf_path, {"type": "preint"})
    s = sc.integrator().settings
    assert (s.tf_eval.name, s.mode.name, s.segments.name, s.step_size) == ("exact", "preint", "cubic", 1.0)
    s = scene(vol, tf_path, {"type": "preint", "shading": "phong"},
              emitters={"sun": {"type": "directional", "direction": [0, 0, -1]}}).integrator().settings
    assert (s.tf_eval.name, s.segments.name) == ("exact", "cells")
    s = scene(vol, tf_path, {"type": "preint", "table_size": 512}).integrator().settings
    assert (s.tf_eval.name, s.segments.name) == ("table", "even")


def test_exact_with_a_table_size_is_refused(ramp):
    vol, tf_path, _ = ramp
    with pytest.raises(Exception, match="table_size: 64 given with tf_eval = 'exact'"):
        scene(vol, tf_path, {"type": "preint", "tf_eval": "exact", "table_size": 64})
    with pytest.raises(Exception, match="tf_eval: unknown value 'fast'"):
        scene(vol, tf_path, {"type": "preint", "tf_eval": "fast"})


def test_a_tf_edit_builds_no_table(ramp, monkeypatch):
    """With the exact TF, moving control values through mi.traverse rebuilds nothing but the
    control-point arrays: no table of any kind is built (the weight table is the TF's never)."""
    vol, tf_path, _ = ramp
    sc = scene(vol, tf_path, {"type": "preint"}, sensor=perspective(res=8))
    render(sc)
    built = []
    real = tables.get_table
    monkeypatch.setattr(tables, "get_table", lambda *a, **k: built.append(a[0]) or real(*a, **k))
    params = mi.traverse(sc)
    ext = np.array(params["cube.interior_medium.tf_extinction"])
    params["cube.interior_medium.tf_extinction"] = mi.TensorXf((ext * 1.3).astype(np.float32))
    params.update()
    img = render(sc)
    assert built == [] and np.all(np.isfinite(img))


# -- gradients ---------------------------------------------------------------------------------
#: (mode, segments) of the gradient checks: every mode on even segments, and the default
#: (preint, cubic), whose derivative kernel is the largest (the walk unrolled over the
#: crossable points, with the curved parts' quadrature: ~45 s to compile here, then cached
#: on disk).  The 1-D modes' cubic pieces were checked the same way (60 s: left out of CI)
GRADIENT_CASES = [(m, "even") for m in MODES] + [("preint", "cubic")]


def gradient_scene(mode, segments):
    """test_gradients' scene; for cubic pieces with a 3-point TF (one point inside the data's
    range: the unrolled walk, and so the derivative kernel, is smallest)."""
    if segments != "cubic":
        return grad.make_scene(mode, table_size=None, segments=segments)
    pts, ext = grad.PTS, grad.EXT
    try:
        grad.PTS, grad.EXT = np.array([0.0, 0.5, 1.0]), np.array([0.0, 8.0, 20.0])
        return grad.make_scene(mode, table_size=None, segments=segments)
    finally:
        grad.PTS, grad.EXT = pts, ext


@pytest.mark.parametrize("mode, segments", GRADIENT_CASES)
def test_exact_tf_gradients_match_finite_differences(mode, segments):
    """tf_extinction, tf_color and extinction_scale through the exact forms, reverse against
    central differences to 2 %, forward against reverse to 1e-4."""
    sc = gradient_scene(mode, segments)
    names = (("tf_extinction", 1e-2), ("tf_color", 1e-3), ("extinction_scale", 1e-3))
    if segments == "cubic":      # each parameter is a derivative kernel of its own
        names = names[:1]
    for name, eps in names:
        params, w, x0, g = grad.check_components(sc, name, eps)
        v = np.random.default_rng(3).standard_normal(x0.size)
        t = grad.forward(sc, params, name, v, w)
        assert abs(t - g @ v) <= 1e-4 * max(abs(g @ v), np.abs(g).sum() * 1e-2), (name, t, g @ v)


@pytest.mark.parametrize("mode, segments", [(m, "even") for m in MODES] + [("preint", "cubic")])
def test_exact_tf_data_gradient_matches_finite_differences(mode, segments):
    """The voxels, along a random direction."""
    sc = gradient_scene(mode, segments)
    params = mi.traverse(sc)
    w = grad.weights()
    x0 = np.array(params[grad.KEY + "data"], dtype=np.float64)
    g = grad.reverse(sc, params, "data", w)
    v = np.random.default_rng(5).standard_normal(x0.size)
    f = grad.at(sc, params, "data", x0, w)
    ref = grad.fd(f, x0.ravel(), v, 1e-4)
    f(x0.ravel())
    assert abs(g @ v - ref) <= 0.02 * abs(ref), (g @ v, ref)


def test_a_tf_of_2_to_the_20_points_renders_as_its_few_point_twin(tmp_path):
    """2^20 control points on the same piecewise-linear function as a 4-point TF (kinks at
    0.3 and 0.6 only): the walk crosses every point between s_f and s_b (a loop bounded by
    them) and the image is the twin's; the records take 40 MiB, the index falls back to a
    binary search."""
    n = 16
    z = (np.arange(n) + 0.5) / n
    np.save(tmp_path / "v.npy", np.broadcast_to((0.28 + 0.04 * z)[:, None, None], (n, n, n)).astype(np.float32))
    few = TransferFunction([0.0, 0.3, 0.6, 1.0], [[0.2, 0.4, 0.9], [0.9, 0.5, 0.1], [0.1, 0.9, 0.3], [0.5, 0.5, 0.5]],
                           [2.0, 40.0, 10.0, 5.0])
    pts = np.linspace(0.0, 1.0, 1 << 20)
    k, c = few(pts)
    many = TransferFunction(pts, c, k)
    def tf_scene(tf):     # in memory (a 2^20-point JSON file would be over the 64 MiB a TF file may have)
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "preint", "segments": "even"}, "sensor": ortho_z(4),
            "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"},
                     "interior": {"type": "tfmedium", "filename": str(tmp_path / "v.npy"),
                                  "tf_points": mi.TensorXf(tf.points.astype(np.float32)),
                                  "tf_color": mi.TensorXf(tf.color.astype(np.float32)),
                                  "tf_extinction": mi.TensorXf(tf.extinction.astype(np.float32))}}})
    imgs = [render(tf_scene(tf)) for tf in (few, many)]
    np.testing.assert_allclose(imgs[1], imgs[0], rtol=2e-5, atol=2e-6)


def test_gradients_of_a_tf_beyond_the_unrolled_bound_are_refused():
    """The derivative pass unrolls the walk a step per control point: more than 64 is refused
    in one line, before any work, naming tf_points and the way out."""
    from preint_cli import error_message
    sc = grad.make_scene("preint", table_size=None, segments="even")
    params = mi.traverse(sc)
    n = exact.MAX_GRAD_POINTS + 1
    params[grad.KEY + "tf_points"] = mi.TensorXf(np.linspace(0, 1, n).astype(np.float32))
    params[grad.KEY + "tf_color"] = mi.TensorXf(np.full((n, 3), 0.5, np.float32))
    params[grad.KEY + "tf_extinction"] = mi.TensorXf(np.full(n, 2.0, np.float32))
    params.update()
    dr.enable_grad(params[grad.KEY + "tf_color"])
    params.update()
    with pytest.raises(Exception) as e:
        mi.render(sc, params)
    assert error_message(e.value).startswith("tf_points: gradients with the exact TF take at most 64 control points")


def test_a_budget_that_caps_the_automatic_table_says_so(ramp, capfd):
    """max_table_mib = 0.001 leaves the full 2-D table 8 entries: the automatic size then loses
    the TF's peaks, and a warning names the budget, the size and the loss (issue 28)."""
    vol, tf_path, _ = ramp
    sc = scene(vol, tf_path, {"type": "preint", "tf_eval": "table", "max_table_mib": 0.001}, sensor=ortho_z(4))
    render(sc)
    out = capfd.readouterr()
    text = out.out + out.err
    assert "max_table_mib: 0.001 MiB caps the automatic table_size at 8 entries" in text, text[-500:]


def test_a_sub_range_of_a_cubic_is_the_cubic_there():
    """cubic.restrict(p, u_a, u_b) is p(u_a + (u_b - u_a) v) (numpy's polynomial), and p itself,
    bit for bit, on [0, 1]."""
    from preint import cubic
    p = random_cubics(64)
    u_a, u_b = RNG.uniform(0, 0.6, 64), RNG.uniform(0.6, 1.0, 64)
    q = np.array([np.array(c) for c in cubic.restrict(tuple(device(*p.T)), mi.Float(u_a), mi.Float(u_b))]).T
    v = np.linspace(0, 1, 7)
    for i in range(64):
        expected = np.polyval(p[i][::-1], u_a[i] + (u_b[i] - u_a[i]) * v)
        np.testing.assert_allclose(np.polyval(q[i][::-1], v), expected, atol=2e-6)
    same = np.array([np.array(c) for c in cubic.restrict(tuple(device(*p.T)), mi.Float(0.0), mi.Float(1.0))]).T
    np.testing.assert_array_equal(same, p.astype(np.float32))
