"""The references themselves: closed forms, agreement with each other, and every mode
against them (design page, section 3)."""
import json
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from helpers import MODES, ortho_z, perspective, preint_integrator, render, scene, write_tf
from preint import references, synthetic
from preint.metrics import rel_rmse

KAPPA, COLOR, BG = 3.0, np.array([0.8, 0.4, 0.2]), 0.5
COMB = os.path.join(os.path.dirname(os.path.dirname(__file__)), "scenes", "tf", "comb.json")


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    d = tmp_path_factory.mktemp("slab")
    np.save(d / "c.npy", np.full((8, 8, 8), 0.5, np.float32))
    tf = write_tf(d / "tf.json", [0, 1], [COLOR, COLOR], [KAPPA, KAPPA])
    return scene(d / "c.npy", tf, preint_integrator("post"), sensor=ortho_z(4), bg=BG)


def test_fine_step_closed_form(slab):
    img, T, h, _ = references.fine_step_image(slab)
    expected = COLOR * (1 - np.exp(-KAPPA)) + np.exp(-KAPPA) * BG
    np.testing.assert_allclose(img, np.broadcast_to(expected, img.shape), rtol=1e-4)
    np.testing.assert_allclose(T, np.exp(-KAPPA), rtol=1e-4)
    assert h <= 1 / 64


def zscores(mean, stderr, expected, n=None, p=None):
    """(mean - expected) / sigma.  Both estimators are mixtures of two outcomes (volpath:
    0 or 1 with P = T; delta tracking: a collision colour in [0, 1] with P = 1 - T, else
    L_bg), so sigma is floored by the binomial sqrt(p (1 - p) / n): a pixel whose n samples
    all came out alike has a sample variance of 0, not its true variance."""
    floor = 1e-6
    if n is not None:
        p = np.clip(expected if p is None else p, 1.0 / n, 1.0 - 1.0 / n)
        floor = np.sqrt(p * (1 - p) / n)
    return (mean - expected) / np.maximum(stderr, floor)


def test_volpath_closed_form(slab):
    mean, se = references.volpath_image(slab, 4096, seed=1)
    z = zscores(mean[..., 0], se[..., 0], np.exp(-KAPPA) * BG, n=4096)
    assert np.abs(z).max() < 4 and abs(z.mean()) < 3 / np.sqrt(z.size)


def test_delta_tracking_emission_closed_form(slab):
    mean, se = references.dtemission_image(slab, 4096, seed=2)
    expected = COLOR * (1 - np.exp(-KAPPA)) + np.exp(-KAPPA) * BG
    z = zscores(mean, se, expected)
    assert np.abs(z).max() < 4 and np.abs(z.mean(axis=(0, 1))).max() < 3 / np.sqrt(z[..., 0].size)


@pytest.fixture(scope="module")
def ml(tmp_path_factory):
    """Marschner-Lobb (24^3) with the high-frequency comb TF: a non-trivial case."""
    d = tmp_path_factory.mktemp("mlref")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24))
    with open(COMB) as f:
        comb = json.load(f)
    comb["extinction"] = [k / 4 for k in comb["extinction"]]   # keep T away from 0 and 1
    (d / "comb.json").write_text(json.dumps(comb))
    return d / "ml.npy", d / "comb.json"


def ml_scene(ml, integrator, res=10):
    return scene(ml[0], ml[1], integrator, sensor=perspective(res), bg=0.3)


@pytest.fixture(scope="module")
def ml_refs(ml):
    sc = ml_scene(ml, preint_integrator("post"))
    fine, T, _, _ = references.fine_step_image(sc)
    dt, dt_se = references.dtemission_image(sc, 8192, seed=3)
    vp, vp_se = references.volpath_image(sc, 8192, seed=4)
    return dict(fine=fine, T=T, dt=dt, dt_se=dt_se, vp=vp[..., 0], vp_se=vp_se[..., 0])


def test_three_references_agree(ml_refs):
    r = ml_refs
    z_dt = zscores(r["dt"], r["dt_se"], r["fine"], n=8192, p=(1 - r["T"])[..., None])
    z_vp = zscores(r["vp"] / 0.3, r["vp_se"] / 0.3, r["T"], n=8192)
    for z in (z_dt, z_vp):
        assert np.mean(z ** 2) < 1.5          # chi^2 per pixel ~ 1: differences are noise
        assert np.abs(z).max() < 5
        assert abs(z.mean()) < 4 / np.sqrt(z.size)
    assert r["T"].min() < 0.6 and r["fine"].std() > 0.02  # the case is not trivial


# Pre-classification interpolates kappa of the voxels, not s: on the comb it is another
# field than volpath's kappa(s(x)); its opacity is checked against volpath on a smooth TF in
# test_convergence.py::test_opacity_against_volpath.
@pytest.mark.parametrize("mode", [m for m in MODES if m != "pre"])
def test_transmittance_of_every_mode_against_volpath(ml, ml_refs, mode):
    """Opacity on the comb TF: every mode's T L_bg within volpath's 3 sigma, at a step where
    its discretisation error is below that noise (the first-order modes need smaller ones)."""
    step = 0.03125 if mode in ("post", "preint_nosa") else 0.125
    sc = ml_scene(ml, preint_integrator(mode, step, table_size=1024, ert_threshold=0.0, emission=False))
    T = render(sc)[..., 0] / 0.3
    z = zscores(ml_refs["vp"] / 0.3, ml_refs["vp_se"] / 0.3, T, n=8192)
    assert np.mean(np.abs(z) > 3) <= 0.02
    assert abs(z.mean()) < 4 / np.sqrt(z.size)


@pytest.mark.parametrize("mode", [m for m in MODES if m != "pre"])
def test_every_mode_converges_to_the_delta_tracking_estimate(ml, ml_refs, mode):
    steps = (0.5, 0.125, 0.03125) if mode == "preint_nosa" else (2.0, 0.5, 0.125)
    noise = rel_rmse(ml_refs["dt"] + ml_refs["dt_se"], ml_refs["dt"])   # the reference's own noise
    errs = [rel_rmse(render(ml_scene(ml, preint_integrator(mode, st, table_size=1024, ert_threshold=0.0))),
                     ml_refs["dt"]) for st in steps]
    assert errs[-1] < errs[0]
    assert errs[-1] < 3 * noise + 0.01, (errs, noise)


def test_dtemission_from_xml(tmp_path):
    np.save(tmp_path / "c.npy", np.full((4, 4, 4), 0.5, np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [COLOR, COLOR], [KAPPA, KAPPA])
    (tmp_path / "s.xml").write_text("""<scene version="3.0.0">
        <integrator type="dtemission"/>
        <sensor type="orthographic">
            <transform name="to_world"><scale value="0.4, 0.4, 1"/>
                <lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0" up="0, 1, 0"/></transform>
            <sampler type="independent"><integer name="sample_count" value="1024"/></sampler>
            <film type="hdrfilm"><integer name="width" value="2"/><integer name="height" value="2"/></film>
        </sensor>
        <emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>
        <shape type="cube">
            <transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
            <bsdf type="null"/>
            <medium type="tfmedium" name="interior">
                <string name="filename" value="c.npy"/><string name="transfer_function" value="tf.json"/>
            </medium>
        </shape></scene>""")
    img = np.array(mi.render(mi.load_file(str(tmp_path / "s.xml"))))
    expected = COLOR * (1 - np.exp(-KAPPA)) + np.exp(-KAPPA) * BG
    se = np.sqrt(COLOR * (1 - COLOR) / 1024 + 0.25 / 1024)   # loose bound on the Bernoulli mix
    assert np.all(np.abs(img.mean(axis=(0, 1)) - expected) < 3 * se / 2)


def test_compare_cli(tmp_path):
    a = np.full((8, 8, 3), 0.5, np.float32)
    b = a.copy()
    b[:4] += 0.1
    mi.Bitmap(a).write(str(tmp_path / "a.exr"))
    mi.Bitmap(b).write(str(tmp_path / "b.exr"))
    r = subprocess.run([sys.executable, "-m", "preint_cli", "compare", str(tmp_path / "b.exr"), str(tmp_path / "a.exr"),
                        "--json", str(tmp_path / "m.json"), "--heatmap", str(tmp_path / "h.png")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    rmse = np.sqrt(0.5 * 0.1 ** 2)                          # half the pixels off by 0.1
    assert m["rmse"] == pytest.approx(rmse, rel=1e-5)
    assert m["rel_rmse"] == pytest.approx(rmse / 0.5, rel=1e-5)
    assert m["psnr"] == pytest.approx(10 * np.log10(0.5 ** 2 / rmse ** 2), rel=1e-5)
    assert 0 < m["flip"] < 1 and "PSNR" in r.stdout
    heat = np.array(mi.Bitmap(str(tmp_path / "h.png")))
    assert heat.shape[:2] == (8, 8) and heat[:4].mean() > heat[4:].mean()   # errors where they are
    # a mismatched size and a missing file are clear errors
    mi.Bitmap(np.zeros((4, 8, 3), np.float32)).write(str(tmp_path / "c.exr"))
    for args, msg in [([tmp_path / "c.exr", tmp_path / "a.exr"], "image sizes differ: 8x4 vs 8x8"),
                      ([tmp_path / "nope.exr", tmp_path / "a.exr"], "test image: file not found")]:
        r = subprocess.run([sys.executable, "-m", "preint_cli", "compare", *map(str, args)],
                           capture_output=True, text=True)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr


def test_monte_carlo_references_write_as_exr(tmp_path):
    """volpath_image returns float32 (as mi.render): Mitsuba's EXR writer takes it (a float64
    array is refused: '[Bitmap] Unexpected field type!'), and the file reads back the image."""
    from preint import references
    np.save(tmp_path / "v.npy", np.linspace(0, 1, 6 ** 3, dtype=np.float32).reshape(6, 6, 6))
    sc = mi.load_string(f"""<scene version="3.0.0"><integrator type="preint"/>
        <sensor type="perspective"><transform name="to_world"><lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0.5"
        up="0, 1, 0"/></transform><film type="hdrfilm"><integer name="width" value="8"/><integer name="height"
        value="8"/></film></sensor><emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
        <shape type="cube"><transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/>
        </transform><bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename"
        value="{tmp_path / 'v.npy'}"/><string name="tf_preset" value="Inferno"/></medium></shape></scene>""")
    img, se = references.volpath_image(sc, 16, seed=1)
    assert img.dtype == np.float32 and se.dtype == np.float64
    mi.util.write_bitmap(str(tmp_path / "v.exr"), img, write_async=False)
    assert np.array_equal(np.array(mi.Bitmap(str(tmp_path / "v.exr"))), img)


def test_flip_in_tiles_is_the_whole_images(monkeypatch):
    """metrics.flip evaluates in tiles (bounded memory): its error map is flip-evaluator's of
    the whole image, bit for bit, and its mean that map's mean (in float64: flip-evaluator's
    own float32 mean drifts, 0.13 % at 4 Mpx)."""
    import flip_evaluator
    from preint import metrics
    monkeypatch.setattr(metrics, "FLIP_TILE", 64)
    rng = np.random.default_rng(2)
    ref = rng.random((150, 130, 3)).astype(np.float32)
    test = np.clip(ref + 0.05 * rng.standard_normal(ref.shape), 0, 1).astype(np.float32)
    mean, heat = metrics.flip(test, ref)
    r, t = (metrics.srgb(x.astype(np.float64)).astype(np.float32) for x in (ref, test))
    error, _, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=False)
    coloured, _, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=True)
    assert mean == pytest.approx(float(np.asarray(error, np.float64).mean()), rel=1e-12)
    assert np.array_equal(heat, np.asarray(coloured))


def test_rotated_scaled_box_agrees_with_all_references(tmp_path):
    """A box rotated and stretched by to_world: the marcher, the quadrature, volpath and
    delta tracking all see the same volume."""
    from helpers import T, UNIT_CUBE
    np.save(tmp_path / "ml.npy", synthetic.marschner_lobb(20))
    tf = write_tf(tmp_path / "tf.json", [0, 0.3, 0.5, 0.7, 1],
                  [[0, 0, 0], [1, 0.3, 0.1], [0.2, 0.6, 1], [1, 1, 0.5], [1, 1, 1]], [0, 3, 10, 4, 12])
    box = (T().translate([0.5, 0.5, 0.5]) @ T().rotate([1, 1, 0], 35) @ T().scale([0.6, 0.5, 0.4])
           @ T().translate([-0.5, -0.5, -0.5]) @ UNIT_CUBE)
    sc = scene(tmp_path / "ml.npy", tf, preint_integrator("preint", 0.25, ert_threshold=0.0),
               sensor=perspective(12), to_world=box, bg=0.4)
    fine = references.fine_step_image(sc, 1 / 32)
    assert rel_rmse(render(sc), fine.image) < 1e-3
    vp, vp_se = references.volpath_image(sc, 2048, seed=8)
    z = zscores(vp[..., 0] / 0.4, vp_se[..., 0] / 0.4, fine.T, n=2048)
    assert np.mean(z ** 2) < 1.5 and np.abs(z).max() < 5 and fine.T.min() < 0.2
    dt, dt_se = references.dtemission_image(sc, 2048, seed=9)
    z = zscores(dt, dt_se, fine.image, n=2048, p=(1 - fine.T)[..., None])
    assert np.mean(z ** 2) < 1.5 and np.abs(z).max() < 5
