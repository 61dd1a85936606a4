"""Bricks and compact textures (issue 27): a volume rendered as N^3 bricks equals the one-
process image to 1e-5 (the reference: ``mi.render`` of the same scene, whole volume, float32
texels); 8- and 16-bit texels equal float32 ones; bad brick flags get one line.

The volume is smooth with a noise floor, the TF has a zero band (empty bricks) and an opaque
peak (early termination across bricks), the camera looks across a brick corner."""
import json
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from preint import distributed
from preint.errors import PreintError

TOL = 1e-5


def volume(shape=(33, 40, 47), dtype=np.uint8, top=255):
    rng = np.random.default_rng(3)
    z, y, x = np.mgrid[0:shape[0], 0:shape[1], 0:shape[2]] / 10.0
    v = np.sin(x * 1.3 + y * 0.7) * np.cos(z * 1.1 - x * 0.4) + 0.3 * rng.random(shape)
    return np.rint((v - v.min()) / (v.max() - v.min()) * top).astype(dtype)


def scene(tmp_path, integrator="", medium="", name="s.xml", vol="v.npy", camera="1.9, 1.4, 2.6"):
    json.dump({"points": [0, 0.3, 0.5, 0.7, 1], "color": [[0, 0, 0], [1, .5, .2], [.2, 1, .3], [.3, .3, 1], [1, 1, 1]],
               "extinction": [0, 0, 40, 5, 60]}, open(tmp_path / "tf.json", "w"))
    xml = f"""<scene version="3.0.0">
<integrator type="preint">{integrator}</integrator>
<sensor type="perspective"><float name="fov" value="40"/>
<transform name="to_world"><lookat origin="{camera}" target="0.5, 0.5, 0.5" up="0, 1, 0"/></transform>
<sampler type="stratified"><integer name="sample_count" value="1"/><boolean name="jitter" value="false"/></sampler>
<film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="40"/>
<string name="pixel_format" value="rgba"/></film></sensor>
<emitter type="directional"><vector name="direction" value="-1, -1, -1"/></emitter>
<emitter type="constant"><rgb name="radiance" value="0.2, 0.3, 0.4"/></emitter>
<shape type="cube"><transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
<bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename" value="{tmp_path / vol}"/>
<string name="transfer_function" value="{tmp_path / 'tf.json'}"/>{medium}</medium></shape></scene>"""
    (tmp_path / name).write_text(xml)
    return str(tmp_path / name)


def one_process(path):
    return np.asarray(mi.render(mi.load_file(path)))


CASES = {
    "preint-even": '<string name="segments" value="even"/>',
    "preint-cells": '<string name="segments" value="cells"/>',
    "preint-cubic": '<string name="segments" value="cubic"/>',
    "post-long-steps": '<string name="classification" value="post"/><float name="step_size" value="2.5"/>',
    "pre": '<string name="classification" value="pre"/>',
    "nosa-skipping": '<string name="classification" value="preint_nosa"/><boolean name="empty_space_skipping" '
                     'value="true"/><string name="segments" value="cells"/>',
    "1d-jitter": '<string name="classification" value="preint_1d"/><boolean name="jitter" value="true"/>',
    "phong": '<string name="shading" value="phong"/>',
    "iso-clip": '<string name="iso_values" value="0.62"/><string name="clip_planes" value="1 0.2 0 -0.6"/>',
}


@pytest.mark.parametrize("case", list(CASES))
def test_bricks_equal_one_process(tmp_path, case):
    np.save(tmp_path / "v.npy", volume())
    path = scene(tmp_path, CASES[case])
    ref = one_process(path)
    assert ref[..., 3].max() > 0.9 and ref[..., 3].min() < 0.1       # opaque and see-through pixels
    for count in (2, 3) if case in ("preint-even", "preint-cells", "preint-cubic") else (2,):   # 27 bricks: ~10 s
        stats = {}
        img = np.asarray(distributed.render(*_plan(path, count), stats=stats))
        assert np.abs(img - ref).max() <= TOL, (count, np.abs(img - ref).max())
        assert stats["rendered"] >= 2


@pytest.mark.parametrize("case", ["preint-cubic", "1d-jitter"])
def test_bricks_composite_in_chunks_of_samples(tmp_path, monkeypatch, case):
    """The samples go through the waves in chunks (bounded client memory): chunks of 333
    samples (not whole rows, nor a divisor of the frame) give the one process's image."""
    np.save(tmp_path / "v.npy", volume())
    path = scene(tmp_path, CASES[case])
    monkeypatch.setattr(distributed, "CHUNK_LANES", 333)
    for count in (2,):
        stats = {}
        img = np.asarray(distributed.render(*_plan(path, count), stats=stats))
        assert np.abs(img - one_process(path)).max() <= TOL, (count, np.abs(img - one_process(path)).max())
        assert len({tuple(b["lanes"]) for b in stats["bricks"]}) == -(-48 * 40 // 333)   # every chunk marched


def test_bricked_frame_too_large_for_the_client_is_refused_first(tmp_path, monkeypatch):
    """A bricked frame whose samples the client cannot hold is refused before any brick
    marches, naming spp."""
    np.save(tmp_path / "v.npy", volume())
    path = scene(tmp_path)
    plan, run = _plan(path, 2)
    monkeypatch.setattr(distributed, "default_budget_gib", lambda: 1e-5)
    marched = []
    with pytest.raises(distributed.PreintError, match=r"^spp: a bricked frame of 1920 samples needs about"):
        distributed.render(plan, lambda tasks: marched.extend(tasks) or run(tasks))
    assert not marched


def _plan(path, count):
    source = ("file", path, {})
    plan = distributed.Plan(source, count, mi.variant(), distributed.ranges_here)
    return plan, distributed.run_here


def test_empty_and_occluded_bricks_are_not_rendered(tmp_path):
    """A volume whose far half is empty for the TF, behind an opaque front: the bricks there
    are never rendered, and the image is the one process's."""
    v = volume()
    v[:, :, v.shape[2] // 2 - 6:] = 0          # s = 0: zero extinction (the far bricks' ghost too)
    np.save(tmp_path / "v.npy", v)
    path = scene(tmp_path, camera="-2.0, 0.5, 0.5")
    stats = {}
    img = np.asarray(distributed.render(*_plan(path, 2), stats=stats))
    assert np.abs(img - one_process(path)).max() <= TOL
    assert stats["skipped"]["empty"] == 4 and stats["rendered"] == 4


@pytest.mark.parametrize("dtype,top,channels", [(np.uint8, 255, 1), (np.uint16, 65535, 2), (np.uint16, 4095, 2)])
def test_byte_texels_equal_float32(tmp_path, dtype, top, channels):
    """8- and 16-bit volumes stored as 1 or 2 bytes a voxel render as float32 texels do."""
    np.save(tmp_path / "v.npy", volume(dtype=dtype, top=top))
    bits = '' if top in (255, 65535) else '<integer name="bits" value="12"/>'
    compact = scene(tmp_path, '<string name="segments" value="cells"/>', bits, name="a.xml")
    wide = scene(tmp_path, '<string name="segments" value="cells"/>',
                 bits + '<string name="voxel_storage" value="float32"/>', name="b.xml")
    a_scene = mi.load_file(compact)
    vol = [s for s in a_scene.shapes()][0].interior_medium()
    assert vol.field.layout == "bytes" and vol.field.channels == channels
    assert vol.field.nbytes == channels * v_count(vol)
    assert np.abs(np.asarray(mi.render(a_scene)) - one_process(wide)).max() <= TOL
    assert "data" not in {k.split(".")[-1] for k in mi.traverse(a_scene).keys()}
    assert "data" in {k.split(".")[-1] for k in mi.traverse(mi.load_file(wide)).keys()}


def v_count(vol):
    return int(np.prod(vol.shape))


def test_brick_reads_only_its_block(tmp_path):
    """A brick's medium stores its block with the ghost voxels, not the volume."""
    from preint import bricks
    v = volume()
    np.save(tmp_path / "v.npy", v)
    path = scene(tmp_path)
    spec = bricks.layout(v.shape, 2, 4)[7]                  # the far corner
    scene_b = distributed._load(("file", path, {}), spec)
    f = [s for s in scene_b.shapes()][0].interior_medium().field
    (z0, z1), (y0, y1), (x0, x1) = spec.block
    assert f.local_shape == (z1 - z0, y1 - y0, x1 - x0) and f.shape == v.shape
    assert np.array_equal(f.texels, v[z0:z1, y0:y1, x0:x1])


def test_threads_load_their_own_bricks(tmp_path):
    """The brick reaches its load as a property written into the scene's XML: three threads
    that load, at the same time, two bricks of one scene and the whole volume (a plain load,
    whose medium Mitsuba's pool may construct on a brick load's thread) each get their own
    block, every time."""
    import threading
    from preint import bricks
    from preint.frames import load_source
    v = volume()
    np.save(tmp_path / "v.npy", v)
    source = ("file", scene(tmp_path), {})
    specs = bricks.layout(v.shape, 2, 4)
    wanted = {0: specs[0], 1: specs[7], 2: None}
    start, got, failed = threading.Barrier(3), {}, []

    def load(k):
        start.wait()
        try:
            for _ in range(6):
                sc = load_source(source, wanted[k])
                got.setdefault(k, []).append(sc.shapes()[0].interior_medium().field.local_shape)
        except Exception as e:              # reported below (a thread's exception is lost)
            failed.append(e)
    threads = [threading.Thread(target=load, args=(k,)) for k in wanted]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failed, failed
    block = lambda spec: tuple(b - a for a, b in spec.block)
    assert got == {0: [block(specs[0])] * 6, 1: [block(specs[7])] * 6, 2: [v.shape] * 6}
    assert block(specs[0]) != block(specs[7]) and block(specs[0]) != v.shape


def test_brick_property_is_checked(tmp_path):
    """The ``brick`` property round-trips its spec, and a bad one is refused in one line that
    names it; a scene whose XML holds no tfmedium element cannot be given a brick."""
    from preint import bricks
    from preint.frames import with_brick
    spec = bricks.with_range(bricks.layout((8, 9, 10), 2, 4)[5], (0.25, 0.75))
    assert bricks.BrickSpec.from_property(spec.to_property()) == spec
    v = volume()
    np.save(tmp_path / "v.npy", v)
    text = open(scene(tmp_path)).read()
    bad = spec.to_property().replace('"block":[[', '"block":[[-3,')
    for prop, message in [("{", r"brick: not JSON"), (bad, r"brick: needs a block of 3 \(start, end\) pairs")]:
        xml = text.replace('name="interior">', f'name="interior"><string name="brick" value=\'{prop}\'/>')
        with pytest.raises(Exception, match=message):
            mi.load_string(xml)
    with pytest.raises(PreintError, match=r'^bricks: the scene holds no <medium type="tfmedium"> element'):
        with_brick('<scene version="3.0.0"/>', spec, "the scene")


def cli(*args):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("flags,message", [
    (["--bricks", "0"], r"--bricks: bricks an axis must lie in \[1, 16\], got 0"),
    (["--bricks", "12"], r"--bricks: 12 bricks an axis is more than the volume's 8 voxels"),
    (["--bricks", "3"], r"--bricks: 3 bricks an axis leave bricks of 2 voxels .* at most 2 here"),
    (["--bricks", "2", "--worker-memory", "lots"], r"--worker-memory: cannot read 'lots' as a memory size"),
    (["--bricks", "2", "--worker-memory", "100MiB"], r"--worker-memory: 0.0977 GiB is too small for brick 0,0,0 "
                                                      r"\(8 x 8 x 8 voxels with its ghost\), which needs about 0.6 GiB"),
    (["--worker-memory", "3GiB"], r"--worker-memory: only with --bricks"),
    (["--bricks", "2", "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "2"],
     r"--scheduler: (cannot reach|tcp://127.0.0.1:9 did not answer)"),
])
def test_bad_brick_flags(tmp_path, flags, message):
    import re
    np.save(tmp_path / "v.npy", volume((8, 8, 8)))
    path = scene(tmp_path)
    r = cli("render", path, "-o", tmp_path / "out.exr", *flags)
    assert r.returncode == 2 and re.search(message, r.stderr) and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not os.path.exists(tmp_path / "out.exr")


def test_bricks_refuse_scattering(tmp_path):
    np.save(tmp_path / "v.npy", volume((8, 8, 8)))
    path = scene(tmp_path, '<string name="scattering" value="single"/>')
    r = cli("render", path, "-o", tmp_path / "out.exr", "--bricks", "2")
    assert r.returncode == 2 and "--bricks: scattering 'single' is not supported" in r.stderr


def test_dask_bricks_survive_a_lost_worker(tmp_path):
    """8 bricks on two local workers, one killed while the frame renders: Dask reruns its
    bricks elsewhere and the image is the one process's."""
    distributed_mod = pytest.importorskip("dask.distributed")
    import signal
    import threading
    np.save(tmp_path / "v.npy", volume((48, 56, 64)))
    path = scene(tmp_path, '<string name="segments" value="cells"/><float name="step_size" value="0.25"/>')
    ref = one_process(path)
    cluster = distributed_mod.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=None, silence_logs=50)
    client = distributed_mod.Client(cluster)
    try:
        run_bricks, run_ranges = distributed.runners(client)
        plan = distributed.Plan(("file", path, {}), 2, mi.variant(), run_ranges)
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_when_busy():
            import time
            for _ in range(400):
                if client.processing() and any(client.processing().values()):
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                    return
                time.sleep(0.01)
        threading.Thread(target=kill_when_busy, daemon=True).start()
        img = np.asarray(distributed.render(plan, run_bricks))
    finally:
        client.close()
        cluster.close()
    assert killed
    assert np.abs(img - ref).max() <= TOL


@pytest.mark.parametrize("segments", ["even", "cells", "cubic"])
def test_float_bricks_terminate_where_one_process_does(tmp_path, segments):
    """A float32 volume (its texels the published ``data``) whose rays turn opaque in the
    second or third brick they cross, seen obliquely: early termination cuts each ray at the
    segment one process's does (a brick's compositor starts from the running T of the bricks
    in front), the step is the whole volume's voxel (not the brick's), and the cells split
    in two at a brick's face are composited once."""
    z, y, x = np.mgrid[0:40, 0:40, 0:40] / 39.0
    v = 0.9 * np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) * 9) + 0.05 * (1 + np.sin(31 * x * y + 17 * z))
    np.save(tmp_path / "f.npy", v.astype(np.float32))
    path = scene(tmp_path, f'<string name="segments" value="{segments}"/>', vol="f.npy", camera="1.9, -1.3, 1.7")
    json.dump({"points": [0, 0.3, 0.6, 1], "color": [[0, 0, 0], [1, .5, .2], [.3, .6, 1], [1, 1, 1]],
               "extinction": [0, 0, 12, 30]}, open(tmp_path / "tf.json", "w"))
    ref_scene = mi.load_file(path)
    ref = np.asarray(mi.render(ref_scene))
    assert ref[..., 3].max() > 0.999                       # terminated rays
    plan, run = _plan(path, 2)
    brick_vol = distributed.scene_medium(distributed._load(plan.source, plan.specs[7]))
    assert brick_vol.field.layout == "float32" and brick_vol.field.local_shape != brick_vol.shape
    assert brick_vol.voxel_size == distributed.scene_medium(ref_scene).voxel_size
    img = np.asarray(distributed.render(plan, run))
    assert np.abs(img - ref).max() <= TOL, float(np.abs(img - ref).max())


@pytest.mark.parametrize("segments", ["cells", "cubic"])
def test_a_ray_grazing_a_dual_edge_at_a_brick_face(tmp_path, segments):
    """One ray (a radiancemeter) through the dual cell [7, 8] that the 16-voxel volume's
    brick face (x = 7.5, texel-centre units) cuts in half, crossing it in two pieces (the
    cell is longer than the step), just after a y face it crosses within FACE_EPS of the
    x = 7 face: one process's march lands on x = 7 and merges that y face; a brick that
    started its pieces at the y face (the last face before its box) split the cell at
    another float and composited a piece twice or not at all (measured: 1.2e-3 off)."""
    n = 16
    np.save(tmp_path / "c.npy", np.full((n, n, n), 0.5, np.float32) + np.linspace(0, 0.1, n, dtype=np.float32))
    json.dump({"points": [0, 1], "color": [[1, .5, .2], [.2, .5, 1]], "extinction": [4, 4]},
              open(tmp_path / "tf.json", "w"))
    w = np.array([1.0, 0.3, 0.01])
    worst = 0.0
    for eps in (2e-5, 4e-5, 6e-5, 8e-5):
        a = np.array([7.0, 6.0 - eps, 7.3]) - 7.6 * w                  # texel-centre, outside the cube
        o, d = (a + 0.5) / n, w / np.linalg.norm(w)
        xml = f"""<scene version="3.0.0"><integrator type="preint"><string name="segments" value="{segments}"/>
</integrator><sensor type="radiancemeter"><point name="origin" x="{o[0]:.17g}" y="{o[1]:.17g}" z="{o[2]:.17g}"/>
<vector name="direction" x="{d[0]:.17g}" y="{d[1]:.17g}" z="{d[2]:.17g}"/>
<film type="hdrfilm"><integer name="width" value="1"/><integer name="height" value="1"/><rfilter type="box"/></film>
<sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
<shape type="cube"><transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
<bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename" value="{tmp_path / 'c.npy'}"/>
<string name="transfer_function" value="{tmp_path / 'tf.json'}"/></medium></shape></scene>"""
        (tmp_path / "r.xml").write_text(xml)
        ref = one_process(str(tmp_path / "r.xml"))
        assert ref.max() > 0.3                                         # the ray crosses the volume
        img = np.asarray(distributed.render(*_plan(str(tmp_path / "r.xml"), 2)))
        worst = max(worst, float(np.abs(img - ref).max()))
    assert worst <= TOL, worst


def test_camera_inside_half_a_voxel_above_a_brick_face(tmp_path):
    """The camera inside the volume between a brick's face (x = 12 voxels of 24) and the
    dual-grid face half a voxel below it, which bounds the cells that cell pieces are owned
    by: the camera's brick -- the waves' origin -- is the one above in that partition, so
    the bricks in front of every ray are done before it and early termination cuts where
    one process's does."""
    z, y, x = np.mgrid[0:24, 0:24, 0:24] / 23.0
    v = 0.9 * np.exp(-((x - .3) ** 2 + (y - .5) ** 2 + (z - .4) ** 2) * 6) + 0.05 * (1 + np.sin(23 * x * y + 11 * z))
    np.save(tmp_path / "f.npy", v.astype(np.float32))
    path = scene(tmp_path, '<string name="segments" value="cubic"/>', vol="f.npy")
    xml = open(path).read().replace('origin="1.9, 1.4, 2.6" target="0.5, 0.5, 0.5"',
                                    'origin="0.49, 0.5, 0.97" target="0.44, 0.5, -0.03"')
    open(path, "w").write(xml)
    json.dump({"points": [0, 0.3, 0.6, 1], "color": [[0, 0, 0], [1, .5, .2], [.3, .6, 1], [1, 1, 1]],
               "extinction": [0, 4, 30, 60]}, open(tmp_path / "tf.json", "w"))
    ref = one_process(path)
    assert ref[..., 3].max() > 0.999
    img = np.asarray(distributed.render(*_plan(path, 2)))
    assert np.abs(img - ref).max() <= TOL, float(np.abs(img - ref).max())


@pytest.mark.parametrize("dtype,top", [(np.float32, None), (np.uint16, 4095)])
def test_a_bricked_render_warns_of_clipped_voxels_once(tmp_path, capfd, dtype, top):
    """Voxels outside the normalised range are clipped with one warning for the volume,
    counting each voxel once (the bricks' ghost voxels overlap), as one process's load."""
    z, y, x = np.mgrid[0:20, 0:20, 0:20] / 19.0
    if top is None:
        v, bits = (x * 1.2 - 0.1).astype(np.float32), ""
    else:
        v, bits = np.rint(x * 5000).astype(np.uint16), '<integer name="bits" value="12"/>'
    expected = int(np.count_nonzero((v < 0) | (v > 1))) if top is None else int(np.count_nonzero(v > top))
    np.save(tmp_path / "w.npy", v)
    path = scene(tmp_path, medium=bits, vol="w.npy")
    capfd.readouterr()
    distributed.render(*_plan(path, 2))
    out = capfd.readouterr()
    lines = [line for line in (out.out + out.err).splitlines() if "map outside [0, 1]" in line]
    assert len(lines) == 1 and f"tfmedium: {expected} voxel(s) of" in lines[0], lines


def test_cli_renders_and_animates_bricks_as_one_process(tmp_path):
    """`preint render --bricks 2` (in this process, then on two local Dask workers) and
    `preint animate --bricks 2`: the files hold the one-process images to 1e-5."""
    pytest.importorskip("dask.distributed")
    np.save(tmp_path / "v.npy", volume((24, 28, 32)))
    path = scene(tmp_path, '<string name="segments" value="cells"/>')
    ref = one_process(path)
    exr = lambda p: np.asarray(mi.Bitmap(str(p)))
    for flags in ([], ["--workers", "2"]):
        r = cli("render", path, "-o", tmp_path / "b.exr", "--bricks", 2, *flags)
        assert r.returncode == 0, r.stderr[-2000:]
        assert np.abs(exr(tmp_path / "b.exr") - ref).max() <= TOL
        import re                   # what the bricks did: every brick rendered or skipped for a reason
        m = re.search(r"preint: bricks: (\d+) of 8 rendered \((\d+) empty for the TF, (\d+) behind opaque ones, "
                      r"(\d+) outside the view\) in \d+ waves; slowest brick [\d.]+ s, largest worker peak", r.stderr)
        assert m and sum(int(v) for v in m.groups()) == 8 and int(m.group(1)) >= 1, r.stderr[-2000:]
    one, two = tmp_path / "one", tmp_path / "two"
    assert cli("animate", path, "--turntable", 2, "-o", one / "f_%02d.exr").returncode == 0
    r = cli("animate", path, "--turntable", 2, "-o", two / "f_%02d.exr", "--bricks", 2)
    assert r.returncode == 0, r.stderr[-2000:]
    for k in range(2):
        assert np.abs(exr(two / f"f_{k:02d}.exr") - exr(one / f"f_{k:02d}.exr")).max() <= TOL


@pytest.mark.parametrize("preset", [None, "Viridis"])
def test_cli_bricks_map_a_preset_onto_the_volumes_range(tmp_path, preset):
    """A volume rendered with a ParaView preset (the CLI's default colour map, or one named)
    as bricks is the one-process image to 1e-5: the preset is mapped onto the whole
    volume's range of s, not onto the one voxel the client's header load reads (which has
    none: the render was refused)."""
    np.save(tmp_path / "v.npy", volume((20, 24, 28)))
    flags = ["--size", "40x32"] + ([] if preset is None else ["--preset", preset])
    r = cli("render", tmp_path / "v.npy", "-o", tmp_path / "a.exr", *flags)
    assert r.returncode == 0, r.stderr[-2000:]
    r = cli("render", tmp_path / "v.npy", "-o", tmp_path / "b.exr", "--bricks", 2, *flags)
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = (np.asarray(mi.Bitmap(str(tmp_path / f))) for f in ("a.exr", "b.exr"))
    assert a[..., :3].std() > 0.01 and np.abs(a - b).max() <= TOL


def test_interrupted_dask_bricks_say_one_line(tmp_path):
    """SIGINT during a bricked frame on local Dask workers: exit 130, one line, no output,
    no Dask warnings ("Sending large graph") nor the resource tracker's leaked semaphores."""
    import signal
    import time
    pytest.importorskip("dask.distributed")
    np.save(tmp_path / "v.npy", volume((40, 40, 40)).astype(np.float32) / 255)
    import socket
    busy = socket.socket()          # port 8787 taken (another Dask's dashboard): no warning about it either
    try:
        busy.bind(("", 8787))
        busy.listen()
    except OSError:
        pass
    p = subprocess.Popen([sys.executable, "-m", "preint_cli", "render", str(tmp_path / "v.npy"), "--size", "1024x1024",
                          "--spp", "16", "-o", str(tmp_path / "o.png"), "--bricks", "2", "--workers", "2"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(12)
    assert p.poll() is None, p.stderr.read()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    busy.close()
    assert p.returncode == 130 and err.strip().splitlines() == ["preint: interrupted by SIGINT, nothing written"], err
    assert not (tmp_path / "o.png").exists()
