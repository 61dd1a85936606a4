"""Real data in: every volume format, ParaView presets, 12-bit tables, real CT proportions."""

import mitsuba as mi
import nrrd
import numpy as np
import pytest

from conftest import shared_file
from helpers import medium_of, perspective, preint_integrator, reference_image, rel_rmse, render, scene, write_tf
from preint import paraview, synthetic
from preint.volume import write_vol

TF = dict(points=[0, 0.3, 0.5, 0.7, 1], color=[[0, 0, 0], [1, 0.3, 0.1], [0.2, 0.6, 1], [1, 1, 0.5], [1, 1, 1]],
          extinction=[0, 3, 10, 4, 12])


@pytest.fixture(scope="module")
def ml16():
    return synthetic.marschner_lobb(16)


def render_file(path, tf, box=None, **medium):
    sc = scene(path, tf, preint_integrator("preint", 1.0), sensor=perspective(10), medium=medium, box=box)
    return render(sc), medium_of(sc)


def test_every_format_renders_the_same_image(tmp_path, ml16):
    """One volume as .npy, .nrrd (raw and gzip), .nhdr + detached data, raw and .vol."""
    tf = write_tf(tmp_path / "tf.json", **TF)
    v16 = np.round(ml16 * 65535).astype(np.uint16)      # integer data: 16-bit everywhere
    np.save(tmp_path / "v.npy", v16)
    nrrd.write(str(tmp_path / "raw.nrrd"), v16, {"encoding": "raw"}, index_order="C")
    nrrd.write(str(tmp_path / "gz.nrrd"), v16, {"encoding": "gzip"}, index_order="C")
    nrrd.write(str(tmp_path / "det.nhdr"), v16, {"encoding": "raw"}, detached_header=True, index_order="C")
    v16.astype(">u2").tofile(tmp_path / "v_be.raw")
    ref, _ = render_file(tmp_path / "v.npy", tf)
    for path, extra in [("raw.nrrd", {}), ("gz.nrrd", {}), ("det.nhdr", {}),
                        ("v_be.raw", dict(dimensions="16 16 16", dtype="uint16", byte_order="big"))]:
        img, _ = render_file(tmp_path / path, tf, **extra)
        np.testing.assert_allclose(img, ref, atol=1e-6, err_msg=path)
    # floats: .vol and little-endian raw float32 hold s as it is
    s = (v16 / 65535.0).astype(np.float32)
    write_vol(tmp_path / "v.vol", s)
    s.astype("<f4").tofile(tmp_path / "v.raw")
    for path, extra in [("v.vol", {}), ("v.raw", dict(dimensions="16 16 16", dtype="float32"))]:
        img, _ = render_file(tmp_path / path, tf, **extra)
        np.testing.assert_allclose(img, ref, atol=1e-5, err_msg=path)


def test_vol_files_are_mitsubas_own_format(tmp_path, ml16):
    """Mitsuba's gridvolume reads what write_vol writes, value for value."""
    write_vol(tmp_path / "v.vol", ml16)
    grid = mi.load_dict({"type": "gridvolume", "filename": str(tmp_path / "v.vol"), "filter_type": "nearest"})
    it = mi.Interaction3f()
    k, j, i = 3, 7, 12
    it.p = mi.Point3f((i + 0.5) / 16, (j + 0.5) / 16, (k + 0.5) / 16)
    assert float(grid.eval_1(it)[0]) == pytest.approx(float(ml16[k, j, i]), abs=1e-6)


def test_raw_with_wrong_size_is_refused(tmp_path):
    tf = write_tf(tmp_path / "tf.json", **TF)
    np.zeros(100, np.uint8).tofile(tmp_path / "v.raw")
    with pytest.raises(Exception, match=r"raw file .*v.raw has 100 bytes, but dimensions 4 x 4 x 4 of uint16 need 128"):
        render_file(tmp_path / "v.raw", tf, dimensions="4 4 4", dtype="uint16")
    with pytest.raises(Exception, match=r"is a raw file: give its 'dimensions'"):
        render_file(tmp_path / "v.raw", tf)


def test_twelve_bit_in_sixteen_bit_words(tmp_path):
    v = np.full((4, 4, 4), 4095, np.uint16)
    np.save(tmp_path / "v.npy", v)
    tf = write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [0, 5])
    _, m12 = render_file(tmp_path / "v.npy", tf, bits=12)
    _, m16 = render_file(tmp_path / "v.npy", tf)
    assert m12.scalar.max() == pytest.approx(1.0) and m16.scalar.max() == pytest.approx(4095 / 65535)


# -- ParaView presets -----------------------------------------------------------------
def test_vtk_piecewise_by_hand():
    """vtkPiecewiseFunction between (0, 0) and (1, 1) with midpoint m and sharpness k."""
    def f(x, m, k):
        nodes = np.array([[0.0, 0.0, m, k], [1.0, 1.0, 0.5, 0.0]])
        return float(paraview.piecewise(np.array([x]), nodes)[0])
    # sharpness 0: linear on each side of the midpoint, through 1/2 at x = m
    assert f(0.25, 0.25, 0.0) == pytest.approx(0.5)
    assert f(0.125, 0.25, 0.0) == pytest.approx(0.25)
    assert f(0.625, 0.25, 0.0) == pytest.approx(0.75)
    # sharpness 1: a step at the midpoint
    assert f(0.24, 0.25, 1.0) == 0.0 and f(0.26, 0.25, 1.0) == 1.0
    # sharpness 0.5, midpoint 0.25, x = 0.625: s = 3/4 after the midpoint shift; the
    # compression gives s' = 1 - (1/2)^7 = 127/128; Hermite with t = (1 - 0.5) * 1:
    # y = h2 + (h3 + h4) t = (3s'^2 - 2s'^3) + (2s'^3 - 3s'^2 + s') / 2
    s = 127 / 128
    expected = (3 * s**2 - 2 * s**3) + 0.5 * (2 * s**3 - 3 * s**2 + s)
    assert f(0.625, 0.25, 0.5) == pytest.approx(expected, abs=1e-12)
    assert expected == pytest.approx(2088769 / 2097152, abs=1e-15)  # exact fraction
    # every curve passes through (y1 + y2) / 2 at the midpoint
    for k in (0.0, 0.3, 0.7):
        assert f(0.4, 0.4, k) == pytest.approx(0.5)


def test_preset_becomes_extinction(tmp_path):
    """Opacity o per unit distance u -> kappa = -ln(1 - o) / u, x range onto the data range."""
    import json
    preset = [{"Name": "A", "RGBPoints": [10, 0, 0, 0, 30, 1, 0.5, 0],
               "Points": [10, 0.0, 0.25, 0.0, 30, 0.5, 0.5, 0.0]},
              {"Name": "B", "RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1], "Points": [0, 0.2, 0.5, 0, 1, 0.2, 0.5, 0]}]
    (tmp_path / "p.json").write_text(json.dumps(preset))
    v = np.linspace(0.2, 0.6, 64, dtype=np.float32).reshape(4, 4, 4)  # data range [0.2, 0.6]
    np.save(tmp_path / "v.npy", v)
    _, m = render_file(tmp_path / "v.npy", tmp_path / "p.json", opacity_unit_distance=0.1)
    # x = 15 (a quarter of the way) is the midpoint: o = 0.25, s = 0.2 + 0.25 * 0.4 = 0.3
    kappa, color = m.tf(np.array([0.3, 0.6]))
    assert kappa[0] == pytest.approx(-np.log(1 - 0.25) / 0.1, rel=1e-3)
    assert kappa[1] == pytest.approx(-np.log(1 - 0.5) / 0.1, rel=1e-6)
    # display colours interpolated as ParaView does (RGB), then made linear for rendering
    lin = paraview.srgb_to_linear
    np.testing.assert_allclose(color[1], lin([1, 0.5, 0]), atol=1e-7)
    np.testing.assert_allclose(color[0], lin([0.25, 0.125, 0]), atol=1e-3)
    _, mb = render_file(tmp_path / "v.npy", tmp_path / "p.json", tf_preset="B", opacity_unit_distance=0.5)
    assert mb.tf(np.array([0.5]))[0][0] == pytest.approx(-np.log(0.8) / 0.5)
    with pytest.raises(Exception, match="tf_preset: no preset named 'C'"):
        render_file(tmp_path / "v.npy", tmp_path / "p.json", tf_preset="C")


# -- the real volumes -------------------------------------------------------------------
@pytest.mark.parametrize("name,bits,extent", [
    ("headsq.nrrd", 12, (1.0, 1.0, 93 * 1.5 / (64 * 3.2))),
    ("walnut.nrrd", 0, (1.0, 96 / 128, 114 / 128)),
    ("nucleon.nrrd", 0, (1.0, 1.0, 1.0)),
])
def test_real_volumes_load_with_their_proportions(tmp_path, name, bits, extent):
    tf = write_tf(tmp_path / "tf.json", [0, 0.2, 0.5, 1], [[1, 1, 1]] * 4, [0, 0, 8, 8])
    path = shared_file(name)
    extra = {"bits": bits} if bits else {}
    img, m = render_file(path, tf, box=extent, **extra)
    np.testing.assert_allclose(m.extent, extent, rtol=1e-6)
    corner = np.array(m.to_world @ mi.ScalarPoint3f(1, 1, 1))
    np.testing.assert_allclose(corner, extent, rtol=1e-6)      # the box itself, not squashed
    assert np.isfinite(img).all() and img.std() > 1e-3


@pytest.mark.parametrize("mode", ["preint_1d", "preint_nosa"])
def test_twelve_bit_tables_on_the_ct_head(tmp_path, mode):
    """table_size 4096 resolves every 12-bit value; the result matches the quadrature."""
    path = shared_file("headsq.nrrd")
    tf = write_tf(tmp_path / "tf.json", [0, 0.2, 0.235, 0.27, 0.3, 0.36, 0.45, 1],
                  [[0.9, 0.55, 0.4]] * 4 + [[1, 0.95, 0.85]] * 4, [0, 0, 3, 0, 0, 12, 30, 40])
    step = 0.0625 if mode == "preint_1d" else 0.015625
    sc = scene(path, tf, preint_integrator(mode, step, table_size=4096, ert_threshold=0.0),
               sensor=perspective(10, origin=(0.5, -2.2, 0.4), target=(0.5, 0.5, 0.34)),
               medium={"bits": 12}, box=(1, 1, 93 * 1.5 / 204.8))
    ref, _ = reference_image(sc, 1 / 32)
    assert rel_rmse(render(sc), ref) < 0.01


def test_float_data_outside_unit_range_is_clipped_with_a_warning(tmp_path, capfd):
    tf = write_tf(tmp_path / "tf.json", **TF)
    np.save(tmp_path / "hu.npy", np.linspace(-1000, 3000, 64, dtype=np.float32).reshape(4, 4, 4))
    _, m = render_file(tmp_path / "hu.npy", tf)
    assert m.scalar.min() == 0.0 and m.scalar.max() == 1.0
    captured = capfd.readouterr()
    assert "map outside [0, 1]" in captured.out + captured.err
    _, m2 = render_file(tmp_path / "hu.npy", tf, range="-1000 3000")
    np.testing.assert_allclose([m2.scalar.min(), m2.scalar.max()], [0.0, 1.0], atol=1e-6)
    assert 0.2 < float(np.median(m2.scalar)) < 0.8


@pytest.mark.parametrize("header, message", [
    ({"spacings": [1.0, float("nan"), 1.0]}, "NRRD 'spacings' give the voxel spacing 1 nan 1"),
    ({"spacings": [1.0, 0.0, 1.0]}, "NRRD 'spacings' give the voxel spacing 1 0 1"),
    ({"spacings": [1.0, -2.0, 1.0]}, "NRRD 'spacings'"),
    ({"space directions": [[0.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]}, "NRRD 'space directions'"),
    ({"space directions": [[float("inf"), 0, 0], [0, 1.0, 0], [0, 0, 1.0]]}, "NRRD 'space directions'")])
def test_a_file_spacing_is_checked_like_the_property(tmp_path, header, message):
    """Issue 28: a header's spacing that is NaN, infinite, 0 or negative is refused naming the
    file and the field (it was silently ignored); the spacing property, which overrides it,
    or honor_spacing false, still render the file."""
    v = np.random.default_rng(2).random((5, 5, 5)).astype(np.float32)     # a cube: spacing 1 1 1 fills the unit box
    path = str(tmp_path / "bad.nrrd")
    nrrd.write(path, v, dict(header, encoding="raw"), index_order="C")
    with pytest.raises(Exception, match=f"filename: {path}: its {message}"):
        scene(path, TF_PATH(tmp_path), preint_integrator("post", 1.0))
    for fix in ({"spacing": "1 1 1"}, {"honor_spacing": False}):
        assert np.isfinite(render(scene(path, TF_PATH(tmp_path), preint_integrator("post", 1.0), medium=fix))).all()


def test_a_vol_bounding_box_is_checked_like_the_property(tmp_path):
    from preint.volume import write_vol
    v = np.random.default_rng(2).random((4, 5, 6)).astype(np.float32)
    path = str(tmp_path / "bad.vol")
    write_vol(path, v, bbox=((0, 0, 0), (1, -1, 1)))
    with pytest.raises(Exception, match=r"filename: .*bad.vol: its .vol bounding box 0 0 0 1 -1 1"):
        scene(path, TF_PATH(tmp_path), preint_integrator("post", 1.0))


def TF_PATH(tmp_path):
    return write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1], [1, 1, 1]], [1, 1])


def test_nrrd_reading_is_bounded_by_its_header(tmp_path):
    """Issue 28: every NRRD encoding and a detached 'data file' read as pynrrd reads them
    (an independent reader), while a stream that inflates beyond the header's sizes, a
    truncated one, and a 'data file' that is a FIFO or a device are refused in one line,
    before more than the header's bytes are held (the 32^3 bomb took 2.2 GB through pynrrd)."""
    import gzip
    import os
    from preint import PreintError
    from preint.volume import read_array
    v = (np.arange(5 * 6 * 7).reshape(5, 6, 7) * 37 % 4096).astype(np.uint16)
    for enc in ("raw", "gzip", "bzip2", "ascii"):
        for detached in (False, True):
            path = str(tmp_path / f"{enc}{int(detached)}.{'nhdr' if detached else 'nrrd'}")
            nrrd.write(path, v, {"encoding": enc, "endian": "big"}, detached_header=detached, index_order="C")
            a, _ = read_array(path)
            b, _ = nrrd.read(path, index_order="C")
            assert a.shape == (5, 6, 7) and np.array_equal(a, b) and np.array_equal(a, v), (enc, detached)
    head = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 32 32 32\nencoding: gzip\n"
    (tmp_path / "bomb.nrrd").write_bytes(head + b"\n" + gzip.compress(bytes(64 << 20)))
    (tmp_path / "short.nrrd").write_bytes(head + b"\n" + gzip.compress(bytes(1000)))
    os.mkfifo(tmp_path / "fifo")
    for target in ("fifo", "/dev/zero"):
        (tmp_path / f"{os.path.basename(target)}.nhdr").write_bytes(head + f"data file: {target}\n\n".encode())
    cases = [("bomb.nrrd", "its gzip stream inflates beyond the 32768 bytes that its header's sizes and type need"),
             ("short.nrrd", "holds 1000 values where its header's sizes give 32768"),
             ("fifo.nhdr", f"fifo.nhdr's 'data file' {tmp_path / 'fifo'} is a FIFO, not a regular file"),
             ("zero.nhdr", "zero.nhdr's 'data file' /dev/zero is a device, not a regular file"),
             ("fifo", f"volume file {tmp_path / 'fifo'} is a FIFO, not a regular file")]
    for name, message in cases:
        with pytest.raises(PreintError) as e:
            read_array(str(tmp_path / name))
        assert str(e.value).startswith("filename: ") and message in str(e.value), (name, str(e.value))


def test_a_volume_without_spacing_fills_the_unit_cube(tmp_path):
    """Issue 28 (the README said spacing defaults to 1): an .npy of 32 x 16 x 8 voxels fills
    the unit cube; spacing "1 1 1" makes the box follow the voxel counts, largest axis 1."""
    np.save(tmp_path / "v.npy", np.full((8, 16, 32), 0.5, np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1], [1, 1, 1]], [1, 1])
    med = lambda **kw: mi.load_dict(dict({"type": "tfmedium", "filename": str(tmp_path / "v.npy"),
                                          "transfer_function": str(tmp_path / "tf.json")}, **kw))
    np.testing.assert_array_equal(med().extent, [1, 1, 1])
    np.testing.assert_array_equal(med(spacing="1 1 1").extent, [1, 0.5, 0.25])
