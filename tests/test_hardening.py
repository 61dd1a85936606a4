"""Hostile inputs and first-hour frictions (issue 38): each refused in one line, exit 2,
before any work and with nothing left behind, or made to work as a user expects."""
import json
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from helpers import write_tf


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def one_line(r, *parts):
    """Exit 2, one line on stderr naming each of ``parts``."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("preint: error: "), r.stderr[-2000:]
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def volume(tmp_path):
    np.save(tmp_path / "v.npy", np.linspace(0, 1, 8 ** 3, dtype=np.float32).reshape(8, 8, 8))
    return tmp_path / "v.npy", write_tf(tmp_path / "tf.json", [0, 1], [[1, 0.5, 0.2]] * 2, [0, 4])


def special_files(tmp_path):
    """A folder, a FIFO, a device and a symbolic-link loop, each where a volume is named."""
    os.mkdir(tmp_path / "folder.npy")
    os.mkfifo(tmp_path / "fifo.npy")
    os.symlink(tmp_path / "loop_b.npy", tmp_path / "loop_a.npy")
    os.symlink(tmp_path / "loop_a.npy", tmp_path / "loop_b.npy")
    return {"folder.npy": "is a folder", "fifo.npy": "is a FIFO", "/dev/zero": "is a device",
            "loop_a.npy": "is a symbolic link that loops"}


def test_a_path_that_is_no_regular_file_is_named_for_what_it_is(tmp_path, volume):
    """As the volume of `preint render`, the TF of --tf, and a tfmedium's filename in a scene:
    'file not found' only for what is missing; the others say what they are (reading a FIFO
    or /dev/zero would block or never end)."""
    _, tf = volume
    for name, what in special_files(tmp_path).items():
        path = name if name.startswith("/") else tmp_path / name
        one_line(run("render", path, "-o", tmp_path / "o.png"), what)
        one_line(run("render", volume[0], "--tf", path, "-o", tmp_path / "o.png"), "--tf", what)
        scene = tmp_path / "s.xml"
        scene.write_text(f'<scene version="3.0.0"><integrator type="preint"/><shape type="cube"><bsdf type="null"/>'
                         f'<transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/>'
                         f'</transform><medium type="tfmedium" name="interior"><string name="filename" value="{path}"/>'
                         f'<string name="transfer_function" value="{tf}"/></medium></shape></scene>')
        one_line(run("render", scene, "-o", tmp_path / "o.png"), "filename", what)
    one_line(run("render", tmp_path / "nothing.npy", "-o", tmp_path / "o.png"), "volume: file not found")
    assert not (tmp_path / "o.png").exists()


def test_a_key_given_twice_in_a_tf_file_is_refused(tmp_path, volume):
    """JSON keeps the last of two equal keys without a word; a TF file that gives one twice
    is refused, naming the key."""
    text = '{"points": [0, 1], "color": [[1, 1, 1], [1, 1, 1]], "extinction": [1, 1], "extinction": [9, 9]}'
    (tmp_path / "twice.json").write_text(text)
    assert json.loads(text)["extinction"] == [9, 9]            # what json alone would take
    one_line(run("render", volume[0], "--tf", tmp_path / "twice.json", "-o", tmp_path / "o.png"),
             "twice.json", '"extinction" twice')


@pytest.mark.parametrize("flags,prop", [(["--range", "0", "1"], "tf_range"), (["--rescale", "1", "-1024"], "rescale")])
def test_preset_placement_with_the_projects_tf_is_refused(tmp_path, volume, flags, prop):
    """--range / --rescale (tf_range, rescale) place a preset's x range; with the project's
    JSON (points over s already) they changed nothing and were ignored: now one line, as with
    a TF given as tensors."""
    vol, tf = volume
    one_line(run("render", vol, "--tf", tf, *flags, "-o", tmp_path / "o.png"), f"{prop}: places a ParaView preset",
             "tf.json")
    assert not (tmp_path / "o.png").exists()


def test_outputs_checked_before_the_render(tmp_path, volume):
    """An output that is a folder, or whose name no file system takes, is refused up front
    (it failed after the whole render, naming the temporary file)."""
    vol, tf = volume
    os.mkdir(tmp_path / "out.png")
    one_line(run("render", vol, "--tf", tf, "-o", tmp_path / "out.png"), "-o:", "is a folder")
    one_line(run("render", vol, "--tf", tf, "-o", tmp_path / ("x" * 300 + ".png")), "-o:", "304 bytes long")


def test_save_scene_is_written_only_when_the_render_succeeds(tmp_path, volume):
    """--save-scene's file stayed behind when the render failed after the scene loaded (here:
    more bricks than voxels); now nothing is written.  On success both files are there and
    the scene renders the same image."""
    vol, tf = volume
    one_line(run("render", vol, "--tf", tf, "--bricks", 12, "--save-scene", tmp_path / "s.xml", "-o",
                 tmp_path / "o.exr"), "--bricks")
    assert not (tmp_path / "s.xml").exists() and not (tmp_path / "o.exr").exists()
    r = run("render", vol, "--tf", tf, "--size", "16x12", "--save-scene", tmp_path / "s.xml", "-o", tmp_path / "o.exr")
    assert r.returncode == 0, r.stderr[-2000:]
    assert run("render", tmp_path / "s.xml", "-o", tmp_path / "again.exr").returncode == 0
    a, b = (np.asarray(mi.Bitmap(str(tmp_path / f))) for f in ("o.exr", "again.exr"))
    assert a[..., :3].max() > 0.05 and np.array_equal(a, b)


def test_video_makes_its_folder(tmp_path, volume):
    """--video into a folder that does not exist yet is made, as -o's frames folder is."""
    pytest.importorskip("imageio_ffmpeg")
    vol, tf = volume
    r = run("animate", vol, "--tf", tf, "--size", "16x16", "--turntable", 2, "-o", tmp_path / "f" / "f_%02d.png",
            "--video", tmp_path / "new" / "deeper" / "v.mp4")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "new" / "deeper" / "v.mp4").stat().st_size > 0


def nrrd_file(path, header_lines, body=b""):
    path.write_bytes(("NRRD0004\n" + "\n".join(header_lines) + "\n\n").encode() + body)
    return path


NRRD_BASE = ["type: uchar", "dimension: 3", "sizes: 4 4 4", "encoding: raw"]


@pytest.mark.parametrize("change,what", [
    (("sizes: 4 4 4", "sizes: 4.5 4 4"), "'sizes: 4.5 4 4' must be whole numbers"),
    (("dimension: 3", "dimension: 2"), "'dimension: 2' but 3 sizes"),
    (("encoding: raw", "encoding: raw\nspacings: 1 2"), "'spacings' has 2 entries for 3 axes"),
    (("encoding: raw", "encoding: raw\nline skip: 2000000000"), "'line skip: 2000000000' passes the end"),
    (("encoding: raw", "encoding: gzip\nbyte skip: 5000000000"), "'byte skip: 5000000000' of a gzip stream"),
])
def test_nrrd_headers_that_lie_are_refused(tmp_path, volume, change, what):
    """pynrrd read 'sizes: 4.5' as 4, took a dimension its sizes contradict and spacings of
    too few axes; a 'line skip' of 2e9 looped for ever and a compressed 'byte skip' inflated
    gigabytes before its refusal: each is one line now, at once."""
    import gzip
    lines = [ln.replace(*change) for ln in NRRD_BASE]
    body = gzip.compress(bytes(64)) if "gzip" in change[1] else bytes(64)
    path = nrrd_file(tmp_path / "v.nrrd", lines, body)
    one_line(run("render", path, "--tf", volume[1], "-o", tmp_path / "o.png"), "v.nrrd", what)


def test_nrrd_ascii_values_outside_the_type_are_refused(tmp_path, volume):
    """uchar 300 wrapped to 44 (numpy's text reader); now refused, naming the value."""
    path = nrrd_file(tmp_path / "a.nrrd", NRRD_BASE[:3] + ["encoding: ascii"], (" ".join(["7"] * 63 + ["300"])).encode())
    one_line(run("render", path, "--tf", volume[1], "-o", tmp_path / "o.png"), "ASCII value 300", "uint8")


def test_a_multi_member_gzip_nrrd_reads_as_its_voxels(tmp_path):
    """A gzip stream of two members (``cat a.gz b.gz``: valid gzip, what parallel
    compressors write) holds the whole volume: the medium reads the same voxels as the raw
    file (it was refused as too short)."""
    import gzip
    v = (np.arange(4 ** 3) % 251).astype(np.uint8)
    raw = nrrd_file(tmp_path / "raw.nrrd", NRRD_BASE, v.tobytes())
    two = nrrd_file(tmp_path / "two.nrrd", [ln.replace("raw", "gzip") for ln in NRRD_BASE],
                    gzip.compress(v[:40].tobytes()) + gzip.compress(v[40:].tobytes()))
    from preint.volume import read_array
    a, b = (np.asarray(read_array(str(p), need_spacing=False)[0]) for p in (raw, two))
    assert np.array_equal(a, b) and np.array_equal(a.ravel(), v)


def test_work_is_bounded_before_the_render(tmp_path, volume):
    """A render whose samples x segments would take days is refused at once, naming spp."""
    vol, tf = volume
    r = run("render", vol, "--tf", tf, "--size", "4096x4096", "--spp", 1 << 20, "-o", tmp_path / "o.png")
    one_line(r, "spp:", "segment steps, over")


def test_empty_preset_and_a_sweep_beside_a_tf_are_refused(tmp_path, volume):
    """--preset "" rendered the default preset without a word; animate --preset P
    --tf-sweep A B dropped P."""
    vol, tf = volume
    one_line(run("render", vol, "--preset", "", "-o", tmp_path / "o.png"), "--preset: an empty name")
    one_line(run("animate", vol, "--preset", "Viridis", "--tf-sweep", tf, tf, "-o", tmp_path / "f_%02d.png"),
             "--preset", "would be ignored")


def test_saved_scene_publishes_the_medium_as_volume(tmp_path, volume):
    """--save-scene's medium has id="volume": its traverse keys are volume.tf_color, ...
    (they were object_<address>.interior_medium..., new every run)."""
    vol, tf = volume
    r = run("render", vol, "--tf", tf, "--size", "8x8", "--save-scene", tmp_path / "s.xml", "-o", tmp_path / "o.png")
    assert r.returncode == 0, r.stderr[-2000:]
    keys = set(mi.traverse(mi.load_file(str(tmp_path / "s.xml"))).keys())
    assert {"volume.tf_color", "volume.tf_extinction", "volume.tf_points"} <= keys, sorted(keys)


def test_a_sweep_of_presets_renders_each_keyframe_as_a_render_of_it(tmp_path):
    """A TF sweep read its preset files with other defaults than the medium (the range [0, 1]
    of s, opacity per unit length): frames differed from renders of the same preset by up to
    82/255.  Now the first and last frames are the renders of the first and last keyframe."""
    np.save(tmp_path / "v.npy", np.linspace(0.1, 0.4, 8 ** 3, dtype=np.float32).reshape(8, 8, 8))
    presets = []
    for name, (c0, c1) in (("a", ([0, 0, 1], [1, 0, 0])), ("b", ([0, 1, 0], [1, 1, 1]))):
        presets.append(tmp_path / f"{name}.json")
        presets[-1].write_text(json.dumps([{"Name": name, "ColorSpace": "RGB", "RGBPoints": [0, *c0, 1, *c1],
                                            "Points": [0, 0.05, 0.5, 0, 1, 0.6, 0.5, 0]}]))
    flags = ["--size", "12x10"]
    r = run("animate", tmp_path / "v.npy", *flags, "--tf-sweep", *presets, "--frames", 3, "-o", tmp_path / "f_%d.exr")
    assert r.returncode == 0, r.stderr[-2000:]
    for k, preset in ((0, presets[0]), (2, presets[1])):
        assert run("render", tmp_path / "v.npy", *flags, "--tf", preset, "-o", tmp_path / "r.exr").returncode == 0
        frame, ref = (np.asarray(mi.Bitmap(str(tmp_path / f))) for f in (f"f_{k}.exr", "r.exr"))
        assert ref[..., :3].std() > 0.01
        np.testing.assert_allclose(frame, ref, atol=1e-6)


def test_numbers_beyond_what_the_scene_holds_name_their_flag(tmp_path, volume):
    """--spp 10^20 reached Mitsuba's XML parser ('could not parse integer value'), 3e9 its
    sampler (rounded up, then refused); --background 1e39 became inf and was blamed on the
    emitter.  Each names its flag now, before anything loads."""
    vol, tf = volume
    one_line(run("render", vol, "--tf", tf, "--spp", "99999999999999999999", "-o", tmp_path / "o.png"),
             "--spp: samples per pixel must lie in [1, 1048576]")
    r = run("render", vol, "--tf", tf, "--spp", 3000000000, "-o", tmp_path / "o.png")
    assert "rounding" not in r.stderr
    one_line(r, "--spp:")
    one_line(run("render", vol, "--tf", tf, "--background", "1e39,0,0", "-o", tmp_path / "o.png"), "--background",
             "at most 1e+38")


@pytest.mark.parametrize("name", ["v.npz", "v.nii.gz", "v.mha", "scan"])
def test_an_unsupported_volume_format_is_named(tmp_path, name):
    """A file that is neither a volume format nor XML: its format named (Mitsuba's XML parser
    said 'No document element found'); an XML scene under another name still loads."""
    p = tmp_path / name
    if name.endswith(".npz"):
        np.savez(p, a=np.zeros((4, 4, 4), np.float32))
    else:
        p.write_bytes(b"\x1f\x8b\x08\x00 not xml")
    fmt = "(no suffix)" if name == "scan" else name[1:]
    one_line(run("render", p, "-o", tmp_path / "o.png"), f"unsupported format '{fmt}'", ".npy", "XML")
    assert not (tmp_path / "o.png").exists()
    odd = tmp_path / "scene.txt"
    odd.write_text('\n  <scene version="3.0.0"/>')
    line = one_line(run("render", odd, "-o", tmp_path / "o.png"))
    assert "tfmedium" in line and "unsupported format" not in line


def _saved(tmp_path, volume, *flags):
    """(extent, tf_extinction) of the scene --save-scene wrote for these flags."""
    from preint.scene import find_tfmedium
    out = tmp_path / "s.xml"
    r = run("render", volume, "--size", "8x8", "-o", tmp_path / "o.png", "--save-scene", out, *flags)
    assert r.returncode == 0, r.stderr
    sc = mi.load_file(str(out))
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("tf_extinction"))
    return np.array(find_tfmedium(sc, "s").extent, np.float64), np.array(params[key], np.float64)


def test_spacing_and_opacity_unit_distance_flags(tmp_path):
    """--spacing stretches the box as the voxel edges say (1 1 2: z twice x); the default
    preset's opacities hold per voxel, and per D of world length with --opacity-unit-distance D
    (kappa D = -ln(1 - o): kappa scales by one voxel's length / D); bad values are refused."""
    v = tmp_path / "v.npy"
    np.save(v, np.random.default_rng(0).random((16, 16, 16)).astype(np.float32))
    ext0, k0 = _saved(tmp_path, v)
    ext1, _ = _saved(tmp_path, v, "--spacing", 1, 1, 2)
    assert np.allclose(ext0, ext0[0]) and np.allclose(ext1 / ext1[0], [1, 1, 2])
    _, k2 = _saved(tmp_path, v, "--opacity-unit-distance", 0.25)
    voxel = ext0[0] / 16
    assert np.allclose(k2, k0 * voxel / 0.25, rtol=1e-5, atol=1e-7) and k0.max() > 0
    one_line(run("render", v, "--spacing", 1, 0, 2, "-o", tmp_path / "o.png"), "--spacing", "1 0 2")
    one_line(run("render", v, "--opacity-unit-distance", "nan", "-o", tmp_path / "o.png"), "--opacity-unit-distance")


def test_echoed_input_is_escaped_and_bounded(volume, tmp_path):
    """What a user gave comes back in the error line escaped (no newline or terminal escape
    reaches the terminal) and bounded (a 100 000-character name is shortened, saying so)."""
    vol, _ = volume
    name = "x" * 100_000 + "\x1b[31mred\nline"
    line = one_line(run("render", vol, "-o", tmp_path / "o.png", "--preset", name), "no preset named", "more characters")
    assert "\x1b" not in line and len(line) < 1000
    line = one_line(run("render", vol, "-o", tmp_path / "o.png", "--size", "\x1b[2J3x\n4"), "--size", "\\x1b[2J3x\\n4")
    assert not os.path.exists(tmp_path / "o.png")


def test_volume_line_says_what_a_slicer_preset_sees(tmp_path):
    """Every volume render prints the voxel type, the raw range and, with an absolute
    (Slicer) preset, the data values it reads and the share of voxels it makes visible
    (numpy's count of voxels above CT-Bone's first non-zero opacity); without the rescale
    of CT stored as HU + 1024 it warns of the opaque block, with one shifting the data far
    below the preset it warns that almost nothing is visible."""
    rng = np.random.default_rng(3)
    raw = np.concatenate([rng.integers(0, 40, 6000), rng.integers(950, 1150, 3000), rng.integers(1500, 2500, 1000)])
    raw = raw[rng.permutation(raw.size)][:4096].reshape(16, 16, 16).astype(np.uint16)
    np.save(tmp_path / "ct.npy", raw)
    first_visible = -16.4458            # CT-Bone: opacity 0 up to here, > 0 above (Slicer's presets.xml)

    def render(*flags):
        r = run("render", tmp_path / "ct.npy", "-o", tmp_path / "o.png", "--size", "16x16", "--preset", "CT-Bone",
                *flags)
        assert r.returncode == 0, r.stderr
        return [ln for ln in r.stderr.splitlines() if ln.startswith("preint: ")]

    lines = render()
    assert lines[0] == (f"preint: ct.npy: uint16 16x16x16, raw values {raw.min()}..{raw.max()}; CT-Bone reads data "
                        f"values {raw.min()}..{raw.max()} (--rescale 1 0); 100 % of the voxels visible")
    assert "opaque block" in lines[1] and "--rescale 1 -1024" in lines[1]
    lines = render("--rescale", "1", "-1024")
    share = float(np.mean(raw.astype(np.float64) - 1024 > first_visible))
    assert f"{100 * share:.3g} % of the voxels visible" in lines[0] and len(lines) == 1
    lines = render("--rescale", "1", "-4000")
    assert "only" in lines[1] and "need no --rescale" in lines[1]


def test_the_culprit_is_the_one_given(volume, tmp_path):
    """A preset range of +-1e308 (its width overflows), an opacity unit distance of 1e-30
    (the preset's extinction it makes), a plane normal of 1e-320 (not zero: too small) and a
    --range whose width overflows are each named for what they are, before any render."""
    vol, _ = volume
    out = tmp_path / "o.png"
    preset = tmp_path / "p.json"
    preset.write_text(json.dumps([{"Name": "X", "RGBPoints": [-1e308, 0, 0, 0, 1e308, 1, 1, 1],
                                   "Points": [-1e308, 0, 0.5, 0, 1e308, 1, 0.5, 0]}]))
    line = one_line(run("render", vol, "-o", out, "--tf", preset), "the preset's points span -1e+308 .. 1e+308")
    assert "Warning" not in line
    one_line(run("render", vol, "-o", out, "--opacity-unit-distance", "1e-30"), "opacity_unit_distance: ")
    one_line(run("render", vol, "-o", out, "--clip", "1e-320", "0", "0", "0"), "plane 0 has a normal of length",
             "too small")
    one_line(run("render", vol, "-o", out, "--clip", "0", "0", "0", "1"), "plane 0 has a zero normal")
    one_line(run("render", vol, "-o", out, "--range", "-1e308", "1e308"), "tf_range: ", "difference finite")
    assert not out.exists()


def test_a_constant_volume_is_named_not_the_preset(tmp_path):
    """A preset maps onto the data's range: a constant volume's message names the volume and
    its one value (it named the package's preset file)."""
    np.save(tmp_path / "c.npy", np.full((4, 4, 4), 0.3, np.float32))
    line = one_line(run("render", tmp_path / "c.npy", "-o", tmp_path / "o.png"),
                    f"filename: {tmp_path / 'c.npy'} holds the one value 0.3", "tf_range")
    assert "paraview.json" not in line


def test_nrrd_sizes_beyond_an_axis_bound_are_named(tmp_path):
    """NRRD sizes of 2^63 - 1 (numpy's int64 wrapped them: 'shape [2, 2, -9223372036854775808]')
    are refused naming the field and the bound."""
    bad = tmp_path / "big.nrrd"
    bad.write_bytes(b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 9223372036854775807 2 2\nencoding: raw\n\n")
    line = one_line(run("render", bad, "-o", tmp_path / "o.png"), "NRRD 'sizes: 9223372036854775807 2 2'",
                    "at most 32768 voxels an axis")
    assert "-9223372036854775808" not in line


def test_scene_includes_are_checked_before_the_loader(tmp_path):
    """An <include> of a FIFO blocked Mitsuba's loader for ever; it is named (as a scene file
    of its kind would be), as is an include that includes itself, within seconds."""
    os.mkfifo(tmp_path / "fifo.xml")
    (tmp_path / "inc.xml").write_text('<scene version="3.0.0"><include filename="fifo.xml"/></scene>')
    (tmp_path / "loop.xml").write_text('<scene version="3.0.0"><include filename="loop.xml"/></scene>')
    one_line(run("render", tmp_path / "inc.xml", "-o", tmp_path / "o.png"), "include in inc.xml",
             "fifo.xml is a FIFO, not a file")
    one_line(run("render", tmp_path / "loop.xml", "-o", tmp_path / "o.png"), "include in loop.xml", "a loop?")
    assert not (tmp_path / "o.png").exists()
