"""`preint render`: renders an XML scene to EXR/PNG; bad input exits non-zero, writes nothing."""
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from helpers import write_tf

SCENE = """<scene version="3.0.0">
    <default name="mode" value="preint"/>
    <default name="kappa_file" value="tf.json"/>
    <integrator type="preint">
        <string name="classification" value="$mode"/>
        <float name="ert_threshold" value="0"/>
    </integrator>
    <sensor type="orthographic">
        <transform name="to_world">
            <scale value="0.4, 0.4, 1"/>
            <lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="stratified"><integer name="sample_count" value="1"/><boolean name="jitter" value="false"/></sampler>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/><rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.5, 0.5, 0.5"/></emitter>
    <shape type="cube">
        <transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
        <bsdf type="null"/>
        <medium type="tfmedium" name="interior">
            <string name="filename" value="v.npy"/>
            <string name="transfer_function" value="$kappa_file"/>
        </medium>
    </shape>
</scene>
"""


@pytest.fixture
def xml(tmp_path):
    np.save(tmp_path / "v.npy", np.full((8, 8, 8), 0.5, np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [[0.8, 0.4, 0.2]] * 2, [2, 2])
    (tmp_path / "scene.xml").write_text(SCENE)
    return tmp_path / "scene.xml"


def run(*args):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)],
                          capture_output=True, text=True)


@pytest.mark.parametrize("mode", ["post", "preint", "preint_1d"])
def test_render_exr_matches_closed_form(xml, tmp_path, mode):
    out = tmp_path / f"{mode}.exr"
    r = run("render", xml, "-o", out, "-D", f"mode={mode}")
    assert r.returncode == 0, r.stderr
    img = np.array(mi.Bitmap(str(out)))
    expected = np.array([0.8, 0.4, 0.2]) * (1 - np.exp(-2)) + np.exp(-2) * 0.5
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(expected, (4, 4, 3)), rtol=5e-3)


def test_render_png_is_srgb(xml, tmp_path):
    out = tmp_path / "x.png"
    assert run("render", xml, "-o", out).returncode == 0
    png = np.array(mi.Bitmap(str(out)), dtype=np.float64)[..., :3] / 255
    lin = np.array([0.8, 0.4, 0.2]) * (1 - np.exp(-2)) + np.exp(-2) * 0.5
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(png[1, 1], srgb, atol=1.5 / 255)


@pytest.mark.parametrize("args,match", [
    (["-D", "mode=bogus"], "classification: unknown mode 'bogus'"),
    (["-D", "kappa_file=missing.json"], "transfer_function: file not found"),
    (["-D", "novalue"], "-D: expected name=value"),
    (["--spp", "0"], "--spp: samples per pixel must lie in [1, 1048576], got 0"),
])
def test_errors_exit_nonzero_without_output(xml, tmp_path, args, match):
    out = tmp_path / "fail.exr"
    r = run("render", xml, "-o", out, *args)
    assert r.returncode != 0
    assert match in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".preint-")]


def test_missing_scene(tmp_path):
    r = run("render", tmp_path / "none.xml", "-o", tmp_path / "x.exr")
    assert r.returncode != 0 and "scene: file not found" in r.stderr


BAD_SCENE = """<scene version="3.0.0">
    <default name="volume" value="v.npy"/>
    <default name="tf" value="tf.json"/>
    <default name="mode" value="preint"/>
    <default name="step" value="1"/>
    <default name="table_size" value="256"/>
    <integrator type="preint">
        <string name="classification" value="$mode"/>
        <float name="step_size" value="$step"/>
        <integer name="table_size" value="$table_size"/>
    </integrator>
    <sensor type="orthographic">
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="tfmedium" name="interior">
            <string name="filename" value="$volume"/>
            <string name="transfer_function" value="$tf"/>
            RAW
        </medium>
    </shape>
</scene>
"""


@pytest.fixture
def bad_inputs(tmp_path):
    import json
    np.save(tmp_path / "v.npy", np.full((4, 4, 4), 0.5, np.float32))
    np.save(tmp_path / "flat.npy", np.zeros((4, 4), np.float32))
    nan = np.full((4, 4, 4), 0.5, np.float32)
    nan[0, 0, 0] = np.inf
    np.save(tmp_path / "nan.npy", nan)
    (tmp_path / "junk.npy").write_bytes(b"\x00garbage")
    np.zeros(10, np.uint8).tofile(tmp_path / "v.raw")
    ok = {"points": [0, 1], "color": [[1, 1, 1]] * 2, "extinction": [1, 1]}
    tfs = {"tf.json": ok, "unsorted.json": dict(ok, points=[0.6, 0.4]),
           "lengths.json": dict(ok, extinction=[1, 1, 1]), "negative.json": dict(ok, extinction=[1, -1]),
           "colour.json": dict(ok, color=[[1, 1, 1], [0, 1.5, 0]])}
    for name, d in tfs.items():
        (tmp_path / name).write_text(json.dumps(d))
    (tmp_path / "malformed.json").write_text('{"points": [0, 1], ')
    (tmp_path / "scene.xml").write_text(BAD_SCENE.replace("RAW", ""))
    (tmp_path / "raw.xml").write_text(BAD_SCENE.replace("RAW", '<string name="dimensions" value="4 4 4"/>'))
    return tmp_path


@pytest.mark.parametrize("xml,defines,match", [
    ("scene.xml", ["volume=missing.npy"], "filename: file not found: BAD/missing.npy (given as 'missing.npy')"),
    ("scene.xml", ["volume=junk.npy"], "filename: cannot read volume"),
    ("scene.xml", ["tf=missing.json"], "transfer_function: file not found: BAD/missing.json (given as 'missing.json')"),
    ("scene.xml", ["tf=malformed.json"], "transfer_function: malformed JSON in"),
    ("scene.xml", ["volume=flat.npy"], "is not a 3-D volume (shape [4, 4])"),
    ("scene.xml", ["volume=nan.npy"], "nan.npy has 1 NaN or infinite voxel(s)"),
    ("raw.xml", ["volume=v.raw"], "v.raw has 10 bytes, but dimensions 4 x 4 x 4 of uint8"),
    ("scene.xml", ["mode=postclassified"], "classification: unknown mode 'postclassified'"),
    ("scene.xml", ["step=0"], "step_size: must be > 0"),
    ("scene.xml", ["step=-2"], "step_size: must be > 0"),
    ("scene.xml", ["tf=unsorted.json"], "unsorted.json: 'points' must be strictly increasing"),
    ("scene.xml", ["tf=lengths.json"], "lengths.json: 'extinction' has 3 entries, but 'points' has 2 entries"),
    ("scene.xml", ["tf=negative.json"], "negative.json: 'extinction' must be >= 0"),
    ("scene.xml", ["tf=colour.json"], "colour.json: 'color' must lie in [0, 1]"),
    ("scene.xml", ["table_size=8192"], "table_size: the full 2-D table at 8192^2 needs 1024 MiB"),
])
def test_bad_input_through_the_cli(bad_inputs, xml, defines, match):
    out = bad_inputs / "out.png"
    args = ["render", bad_inputs / xml, "-o", out]
    for d in defines:
        args += ["-D", d]
    r = run(*args)
    assert r.returncode == 2, r.stderr
    assert match.replace("BAD", str(bad_inputs)) in r.stderr, r.stderr      # missing files: the resolved path
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    assert not [p for p in os.listdir(bad_inputs) if p.startswith(".preint-")]


def test_a_sample_count_of_zero_is_refused(tmp_path):
    """Issue 28: a stratified sampler's sample_count 0 was rounded to 1 by Mitsuba (a
    warning only) and rendered; the plugin never sees the 0, the CLI's load does."""
    np.save(tmp_path / "v.npy", np.full((4, 4, 4), 0.5, np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1], [1, 1, 1]], [1, 1])
    xml = ('<scene version="3.0.0"><integrator type="preint"/><sensor type="orthographic">'
           '<sampler type="stratified"><integer name="sample_count" value="$spp"/></sampler>'
           '<film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film></sensor>'
           '<shape type="cube"><bsdf type="null"/><transform name="to_world"><scale value="0.5"/>'
           '<translate value="0.5,0.5,0.5"/></transform><medium type="tfmedium" name="interior">'
           f'<string name="filename" value="{tmp_path / "v.npy"}"/>'
           f'<string name="transfer_function" value="{tmp_path / "tf.json"}"/></medium></shape></scene>')
    (tmp_path / "s.xml").write_text(xml)
    r = run("render", tmp_path / "s.xml", "-o", tmp_path / "x.png", "-D", "spp=0")
    assert r.returncode == 2 and r.stderr.strip().endswith(
        "preint: error: sample_count: the StratifiedSampler's sample_count is below 1 (Mitsuba rounded it to 1); "
        "give 1 or more"), r.stderr
    assert not (tmp_path / "x.png").exists()
    assert run("render", tmp_path / "s.xml", "-o", tmp_path / "x.png", "-D", "spp=4").returncode == 0
