"""Pre-integrated isosurfaces (``iso_values``) against a sphere in closed form: the
silhouette, the hit point and per-pixel Lambert shading, at one voxel and at four."""
import numpy as np
import pytest

import mitsuba as mi
from helpers import MODES, render, scene, sun, write_tf

T4 = mi.ScalarTransform4f
N, R, C0 = 40, 0.3, np.array([0.5, 0.5, 0.5])
LIGHT = np.array([0.4, -0.3, -1.0]) / np.linalg.norm([0.4, -0.3, -1.0])    # where the light travels
E, KA, KD = 1.3, 0.1, 0.7
RES, HALF = 48, 0.45


def sphere_field():
    """s = 0.5 + 2 (R - |x - c|): a distance field, the sphere |x - c| = R at s = 0.5."""
    x = (np.arange(N) + 0.5) / N
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    d = np.sqrt((X - C0[0]) ** 2 + (Y - C0[1]) ** 2 + (Z - C0[2]) ** 2)
    return np.clip(0.5 + 2.0 * (R - d), 0.0, 1.0).astype(np.float32)


def sphere_scene(folder, step, mode="preint", tf="zero.json", light=True, **kw):
    integ = {"type": "preint", "classification": mode, "step_size": step, "ert_threshold": 0.0,
             "iso_values": "0.5", "specular": 0.0, "ambient": KA, "diffuse": KD, **kw}
    if integ["iso_values"] is None:                 # no isosurface (then no Phong coefficients either)
        integ = {k: v for k, v in integ.items() if k not in ("iso_values", "specular", "ambient", "diffuse")}
    sensor = {"type": "orthographic",
              "to_world": T4().look_at(origin=[0.5, 0.5, 3], target=[0.5, 0.5, 0], up=[0, 1, 0]) @ T4().scale([HALF, HALF, 1]),
              "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}, "pixel_format": "rgba"}}
    # a black environment: the surface and volume alone
    return scene(folder / "sphere.npy", folder / tf, integ, sensor=sensor, bg=0.0,
                 emitters=sun(LIGHT, E) if light else None)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("iso")
    np.save(d / "sphere.npy", sphere_field())
    # zero extinction everywhere: the surface alone; its colour is the TF's at s = 0.5 (held
    # around it, so that the 256-entry TF has it exactly)
    write_tf(d / "zero.json", [0, 0.4, 0.6, 1], [[0.2, 0.4, 0.9], [0.9, 0.6, 0.3], [0.9, 0.6, 0.3], [0.1, 0.1, 0.1]],
             [0, 0, 0, 0])
    return d


def closed_form():
    """(covered, Lambert image) of the sphere seen from +z orthographically, pixel centres."""
    u = (np.arange(RES) + 0.5) / RES
    x = 0.5 + HALF * (2 * u - 1)[None, :]       # looking down -z with up +y: film x along +x, y along -y
    y = 0.5 + HALF * (1 - 2 * u)[:, None]
    x, y = np.broadcast_to(x, (RES, RES)), np.broadcast_to(y, (RES, RES))
    r2 = (x - C0[0]) ** 2 + (y - C0[1]) ** 2
    covered = r2 < R * R
    z = C0[2] + np.sqrt(np.maximum(R * R - r2, 0.0))
    n = np.stack([x - C0[0], y - C0[1], z - C0[2]], axis=-1) / R
    lam = KA + KD * E * np.maximum(n @ -LIGHT, 0.0)
    return covered, lam[..., None] * np.array([0.9, 0.6, 0.3])


@pytest.mark.parametrize("step", [1.0, 4.0])
def test_sphere_silhouette_and_lambert_shading(folder, step):
    img = render(sphere_scene(folder, step))
    covered, expected = closed_form()
    hit = img[..., 3] > 0.5
    # the silhouette: the pixels the closed form covers, but for a ring one pixel wide
    assert abs(hit.sum() - covered.sum()) <= 0.03 * covered.sum(), (hit.sum(), covered.sum())
    inner = covered & (np.hypot(*np.meshgrid(np.arange(RES) + 0.5 - RES / 2, np.arange(RES) + 0.5 - RES / 2))
                       < 0.85 * R / (2 * HALF) * RES)
    assert hit[inner].all()                                       # no holes, also at four voxels
    err = np.abs(img[..., :3][inner] - expected[inner])
    assert err.max() < 0.03 and err.mean() < 0.006, (err.max(), err.mean())


def test_hit_is_refined_on_the_field(folder):
    """The surface is where s = 0.5 to 1e-3 voxel: the depth of the hit gives the image at
    one voxel and four the same shading (the bisection, not the step, decides it)."""
    a, b = render(sphere_scene(folder, 1.0)), render(sphere_scene(folder, 4.0))
    covered, _ = closed_form()
    assert np.abs(a - b)[covered & (a[..., 3] > 0.5) & (b[..., 3] > 0.5)].max() < 2e-3


@pytest.mark.parametrize("mode", [m for m in MODES if m != "preint_nosa"])   # (nosa: no self-attenuation)
def test_every_mode_composites_a_surface_inside_a_volume(folder, mode):
    """A homogeneous fog (kappa 2, colour g) around the opaque surface: each pixel is
    g (1 - e^{-kappa L}) + e^{-kappa L} S, L = 1 - z_hit the fog in front of the sphere (closed
    form) and S the surface alone, in the fog TF's colour at the iso value (g); beside the
    sphere, the fog of the whole box."""
    g, kappa = np.array([0.3, 0.8, 0.3]), 2.0
    write_tf(folder / "fog.json", [0, 1], [g.tolist()] * 2, [kappa, kappa])
    fog = render(sphere_scene(folder, 1.0, mode, tf="fog.json"))
    alone = render(sphere_scene(folder, 1.0, mode))
    covered, _ = closed_form()
    u = (np.arange(RES) + 0.5) / RES
    x, y = np.meshgrid(0.5 + HALF * (2 * u - 1), 0.5 + HALF * (1 - 2 * u))
    r2 = (x - C0[0]) ** 2 + (y - C0[1]) ** 2
    inner = r2 < (0.7 * R) ** 2            # (towards the rim the depth is ever more sensitive to r)
    T_front = np.exp(-kappa * (1.0 - (C0[2] + np.sqrt(np.maximum(R * R - r2, 0)))))[..., None]
    S = alone[..., :3] / np.array([0.9, 0.6, 0.3]) * g             # the same Lambert factor, colour g
    expected = g * (1 - T_front) + T_front * S
    np.testing.assert_allclose(fog[..., :3][inner], expected[inner], atol=2e-3)
    assert (fog[..., 3][inner] > 0.9999).all()
    outside = r2 > (1.1 * R) ** 2
    np.testing.assert_allclose(fog[..., :3][outside], np.broadcast_to(g * (1 - np.exp(-kappa)), fog[..., :3][outside].shape),
                               atol=2e-3)


def test_iso_values_keep_cells_from_being_skipped(folder):
    """A zero TF makes every cell empty but for those the iso value passes through."""
    a = render(sphere_scene(folder, 1.0, empty_space_skipping=True))
    b = render(sphere_scene(folder, 1.0, empty_space_skipping=False))
    np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("value,match", [("0.5 0.2", "strictly increasing"), ("1.5", r"in \[0, 1\]"),
                                         ("nan", r"in \[0, 1\]"), ("x", "expected numbers")])
def test_bad_iso_input(folder, value, match):
    with pytest.raises(Exception, match=f"iso_values: .*{match}"):
        sphere_scene(folder, 1.0, iso_values=value)


def test_no_holes_on_a_one_voxel_shell_at_four_voxels(folder):
    """s rises from 0 to 1 within about a voxel at the sphere: a narrow TF peak there, point
    sampled every four voxels, loses pixels; the isosurface, found from (s_f, s_b), none."""
    x = (np.arange(N) + 0.5) / N
    Z, Y, X = np.meshgrid(x, x, x, indexing="ij")
    d = np.sqrt((X - 0.5) ** 2 + (Y - 0.5) ** 2 + (Z - 0.5) ** 2)
    np.save(folder / "shell.npy", np.clip(0.5 + N * (R - d), 0.0, 1.0).astype(np.float32))
    write_tf(folder / "peak.json", [0, 0.45, 0.5, 0.55, 1], [[1, 1, 1]] * 5, [0, 0, 400, 0, 0])
    u = (np.arange(RES) + 0.5) / RES
    xx, yy = np.meshgrid(0.5 + HALF * (2 * u - 1), 0.5 + HALF * (1 - 2 * u))
    inner = (xx - 0.5) ** 2 + (yy - 0.5) ** 2 < (0.9 * R) ** 2

    sc = sphere_scene(folder, 4.0, tf="zero.json")
    med = next(k for k in mi.traverse(sc).keys() if k.endswith("data"))
    params = mi.traverse(sc)
    params[med] = mi.TensorXf(np.load(folder / "shell.npy")[..., None])
    params.update()
    iso = render(sc)
    peak = mi.load_dict({"type": "scene", "integrator": {"type": "preint", "classification": "post", "step_size": 4.0,
                                                         "segments": "even"},
                         "sensor": sc.sensors()[0],
                         "cube": {"type": "cube", "to_world": T4().translate([0.5] * 3) @ T4().scale(0.5),
                                  "bsdf": {"type": "null"},
                                  "interior": {"type": "tfmedium", "filename": str(folder / "shell.npy"),
                                               "transfer_function": str(folder / "peak.json")}}})
    post = render(peak)
    assert (iso[..., 3][inner] > 0.999).all()
    assert (post[..., 3][inner] < 0.5).mean() > 0.2            # post at four voxels: holes


def test_isosurfaces_keep_the_volume_scattering(folder):
    """Isosurfaces on in a scattering volume: beside the surface (rays that never cross it)
    the image is the one without isosurfaces, and the surface shows in front of the rest."""
    from preint.tf import TransferFunction
    TransferFunction([0, 1], [[0, 0, 0]] * 2, [1.0, 1.0], albedo=[0.8, 0.8]).save(folder / "scat.json")
    a = render(sphere_scene(folder, 1.0, tf="scat.json", scattering="single", emission=False, iso_values=None))
    b = render(sphere_scene(folder, 1.0, tf="scat.json", scattering="single", emission=False))
    plain = render(sphere_scene(folder, 1.0, tf="scat.json", scattering="single", emission=False, iso_values="0.5",
                                iso_opacity=0.0))
    u = (np.arange(RES) + 0.5) / RES
    xx, yy = np.meshgrid(0.5 + HALF * (2 * u - 1), 0.5 + HALF * (1 - 2 * u))
    beside = (xx - 0.5) ** 2 + (yy - 0.5) ** 2 > (1.1 * R) ** 2
    assert a[..., :3].max() > 0.03                              # the volume scatters
    np.testing.assert_allclose(b[beside], a[beside], atol=1e-5)
    np.testing.assert_allclose(plain, a, atol=1e-4)             # a transparent surface changes nothing
    assert (b[..., 3][~beside & (b[..., 3] > 0)] > 0.999).mean() > 0.5
