"""A constant volume: every mode against the closed form c (1 - e^{-kL}) + e^{-kL} L_bg."""
import numpy as np
import pytest

from helpers import (MODES, PATHS, T, UNIT_CUBE, luminance, ortho_z, preint_integrator, render,
                     scene, write_tf)

KAPPA, COLOR, BG, N = 3.0, np.array([0.8, 0.4, 0.2]), 0.5, 16


@pytest.fixture
def files(tmp_path):
    vol = tmp_path / "const.npy"
    np.save(vol, np.full((N, N, N), 0.5, np.float32))  # constant: no min/max normalisation
    tf = write_tf(tmp_path / "tf.json", [0, 1], [COLOR, COLOR], [KAPPA, KAPPA])
    black = write_tf(tmp_path / "black.json", [0, 1], [[0, 0, 0]] * 2, [KAPPA, KAPPA])
    return vol, tf, black


def expect(L, color=COLOR):
    return color * (1 - np.exp(-KAPPA * L)) + np.exp(-KAPPA * L) * BG


def to_variant(rgb, img):
    return rgb if img.shape[-1] == 3 else luminance(rgb)[..., None]


def segment_lengths(path, step, L=1.0):
    """The lengths (unit-cube z) of the segments a ray down the N^3 volume is composited as:
    even segments of step / N from the entry, the last one partial; cell pieces (the
    defaults: cubic) end at the dual grid's faces, the planes through voxel centres (half a
    voxel at each end), none longer than a voxel there (steps >= 1)."""
    d = step / N
    if path == "table/even":
        n = int(np.floor(L / d + 1e-9))
        return [d] * n + ([L - n * d] if L - n * d > 1e-9 else [])
    return [0.5 / N] + [1.0 / N] * (int(round(L * N)) - 1) + [0.5 / N]


def nosa_expected(lengths, color=COLOR):
    """preint_nosa's closed form: each segment emits kappa c d_i (no self-attenuation) behind
    the transmittance e^{-kappa t_i} of those in front, then e^{-kappa L} L_bg."""
    t = np.concatenate([[0.0], np.cumsum(lengths)])
    return sum(np.exp(-KAPPA * t[i]) * KAPPA * color * d for i, d in enumerate(lengths)) + np.exp(-KAPPA * t[-1]) * BG


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("step", [1.0, 2.5, 7.0])
def test_closed_form_every_mode(files, mode, step, path, variant):
    """Every mode on both paths, steps 1, 2.5 and 7 voxels (2.5 and 7 leave a partial last
    segment on the even path): opacity exact; colour c (1 - e^-kL) + e^-kL L_bg, and
    preint_nosa its own closed form over the segments it composites."""
    vol, tf, black = files
    integ = preint_integrator(mode, step, ert_threshold=0.0, **PATHS[path])
    img = render(scene(vol, tf, integ, bg=BG))
    opacity = render(scene(vol, black, integ, bg=BG))
    # Opacity (black TF: image = T L_bg) is exact in every mode.
    np.testing.assert_allclose(opacity, np.exp(-KAPPA) * BG, rtol=5e-3)
    want = nosa_expected(segment_lengths(path, step)) if mode == "preint_nosa" else expect(1.0)
    np.testing.assert_allclose(img, np.broadcast_to(to_variant(want, img), img.shape), rtol=5e-3)


@pytest.mark.parametrize("step", [1.0, 2.0, 4.0])
def test_nosa_colour_is_its_own_closed_form(files, step, variant):
    """Sum_i e^{-k i d} k c d + e^{-kL} L_bg when the step divides the path."""
    vol, tf, _ = files
    d = step / N
    n_seg = int(round(1.0 / d))
    expected = sum(np.exp(-KAPPA * i * d) * KAPPA * COLOR * d for i in range(n_seg)) \
        + np.exp(-KAPPA) * BG
    img = render(scene(vol, tf, preint_integrator("preint_nosa", step, ert_threshold=0.0, segments="even"), bg=BG))
    np.testing.assert_allclose(img, np.broadcast_to(to_variant(expected, img), img.shape), rtol=5e-3)
    # and it is not the exact answer: the approximation is visible at these steps
    assert abs(img.mean() / to_variant(expect(1.0), img).mean() - 1) > 0.02


@pytest.mark.parametrize("mode", MODES)
def test_box_follows_to_world(files, mode):
    """A box stretched to 2 x 1 x 0.5 along the view: path length 0.5, any step."""
    vol, tf, _ = files
    box = T().scale([2.0, 1.0, 0.5]) @ UNIT_CUBE
    sensor = ortho_z(res=6, center=(1.0, 0.5))
    img = render(scene(vol, tf, preint_integrator(mode, 1.5, ert_threshold=0.0), sensor=sensor,
                       to_world=box, bg=BG))
    if mode != "preint_nosa":
        np.testing.assert_allclose(img, np.broadcast_to(expect(0.5), img.shape), rtol=5e-3)


def test_rays_that_miss_see_the_background(files):
    vol, tf, _ = files
    sensor = ortho_z(res=8, half=1.0)  # covers [-0.5, 1.5]^2: the border misses the cube
    img = render(scene(vol, tf, preint_integrator("preint"), sensor=sensor, bg=BG))
    np.testing.assert_allclose(img[0, 0], BG, rtol=1e-6)
    np.testing.assert_allclose(img[4, 4], expect(1.0), rtol=5e-3)


def test_early_ray_termination_bounds_the_error(tmp_path):
    vol = tmp_path / "const.npy"
    np.save(vol, np.full((N, N, N), 0.5, np.float32))
    tf = write_tf(tmp_path / "dense.json", [0, 1], [COLOR, COLOR], [12.0, 12.0])
    exact = render(scene(vol, tf, preint_integrator("post", ert_threshold=0.0), bg=BG))
    ert = render(scene(vol, tf, preint_integrator("post", ert_threshold=0.05), bg=BG))
    full = COLOR * (1 - np.exp(-12.0)) + np.exp(-12.0) * BG
    np.testing.assert_allclose(exact[4, 4], full, rtol=1e-4)
    diff = np.abs(ert - exact).max()
    assert 0 < diff <= 0.05 * max(COLOR.max(), BG)  # stopped early; bias below T_stop * radiance


def test_emitting_surface_behind_the_volume(files):
    """With an area light behind the volume instead of an environment, the background
    is that light, seen through the null cube: c (1 - e^{-kL}) + e^{-kL} L_e."""
    import mitsuba as mi
    vol, tf, _ = files
    sc = mi.load_dict({
        "type": "scene", "integrator": preint_integrator("post", 0.5, ert_threshold=0.0),
        "sensor": ortho_z(4),
        "light": {"type": "rectangle", "to_world": T().translate([0.5, 0.5, -1.0]) @ T().scale(2.0),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [2.0, 2.0, 2.0]}}},
        "cube": {"type": "cube", "to_world": UNIT_CUBE, "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": str(vol), "transfer_function": str(tf)}}})
    img = render(sc)
    expected = COLOR * (1 - np.exp(-KAPPA)) + np.exp(-KAPPA) * 2.0
    np.testing.assert_allclose(img, np.broadcast_to(expected, img.shape), rtol=5e-3)


@pytest.mark.parametrize("mode", MODES)
def test_early_ray_termination_cuts_after_the_first_segment_below(tmp_path, mode):
    """A ray stops right after the first whole segment that takes T below the threshold
    and shows T_n L_bg behind it: c (1 - T_n) + T_n L_bg, T_n = e^{-k n d}, exactly
    (without self-attenuation a segment emits c k d, not c alpha)."""
    vol = tmp_path / "const.npy"
    np.save(vol, np.full((N, N, N), 0.5, np.float32))
    k = 1.5 * N                                   # optical depth 1.5 per voxel
    tf = write_tf(tmp_path / "dense.json", [0, 1], [COLOR, COLOR], [k, k])
    for thr, n in ((0.3, 1), (0.05, 2), (0.01, 4)):   # e^{-1.5 n}: 0.22, 0.0498, 0.0025
        img = render(scene(vol, tf, preint_integrator(mode, 1.0, ert_threshold=thr, segments="even"), bg=BG))
        T_n = np.exp(-1.5 * n)
        emitted = 1.5 * sum(np.exp(-1.5 * i) for i in range(n)) if mode == "preint_nosa" else 1 - T_n
        np.testing.assert_allclose(img[4, 4], COLOR * emitted + T_n * BG, rtol=2e-3)
