"""`preint animate`: frames from one loaded scene equal single renders; resume; a failing
frame is reported and the rest go on; the video holds the frames."""
import json
import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from robustness_cases import scene_xml


@pytest.fixture
def scene(tmp_path):
    np.save(tmp_path / "v.npy", np.random.default_rng(0).random((16, 16, 16)).astype(np.float32))
    (tmp_path / "tf.json").write_text(json.dumps({"points": [0, 1], "color": [[1, 0.5, 0.2], [0.2, 0.5, 1]],
                                                  "extinction": [0, 8]}))
    # a box filter: with the film's default Gaussian, pixels sum several samples by parallel
    # atomics, whose order (and so the last bit) differs between any two runs
    xml = scene_xml().replace('type="independent"', 'type="stratified"').replace(
        '<integer name="sample_count" value="$spp"/>', '<integer name="sample_count" value="$spp"/><boolean name="jitter" value="false"/>'
    ).replace('<integer name="height" value="$res"/>', '<integer name="height" value="$res"/><rfilter type="box"/>')
    (tmp_path / "scene.xml").write_text(xml.replace('origin="0.5, 0.5, 3"', 'origin="0.5, -1.5, 2"').replace(
        'up="0, 1, 0"', 'up="0, 0, 1"'))
    return tmp_path / "scene.xml"


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def png(path):
    return np.array(mi.Bitmap(str(path)))


def exr(path):
    return np.array(mi.Bitmap(str(path)), dtype=np.float64)


def rotated_render(xml, angle, out):
    """The scene rendered with its camera turned by ``angle`` degrees about its up axis
    through the volume's centre, by Rodrigues' formula in numpy (not the CLI's code)."""
    import preint  # noqa: F401
    sc = mi.load_file(str(xml), res="32")
    params = mi.traverse(sc.sensors()[0])
    M = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    k = M[:3, 1] / np.linalg.norm(M[:3, 1])
    a = np.radians(angle)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    c = np.array([0.5, 0.5, 0.5])
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, c - R @ c
    params["to_world"] = mi.ScalarTransform4f(mi.ScalarMatrix4f(A @ M))
    params.update()
    mi.Bitmap(mi.render(sc)).write(str(out))
    return exr(out)


def test_turntable_frames_equal_single_renders(scene, tmp_path):
    r = cli("animate", scene, "--turntable", 4, "-o", tmp_path / "f_%02d.exr", "--video", tmp_path / "t.mp4")
    assert r.returncode == 0, r.stderr[-2000:]
    single = tmp_path / "single.exr"
    assert cli("render", scene, "-o", single).returncode == 0
    np.testing.assert_array_equal(exr(tmp_path / "f_00.exr"), exr(single))     # frame 0: the scene
    np.testing.assert_allclose(exr(tmp_path / "f_01.exr"), rotated_render(scene, 90, tmp_path / "r.exr"), atol=1e-5)
    assert np.abs(exr(tmp_path / "f_02.exr") - exr(single)).max() > 1e-2
    import imageio_ffmpeg
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "t.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (32, 32) and sum(1 for _ in reader) == 4


def test_resume_renders_only_missing_frames(scene, tmp_path):
    pattern = tmp_path / "f_%02d.png"
    assert cli("animate", scene, "--turntable", 3, "-o", pattern).returncode == 0
    kept = os.path.getmtime(tmp_path / "f_00.png")
    os.remove(tmp_path / "f_01.png")
    r = cli("animate", scene, "--turntable", 3, "-o", pattern)
    assert r.returncode == 0 and (tmp_path / "f_01.png").exists()
    assert os.path.getmtime(tmp_path / "f_00.png") == kept


def test_resume_renders_unreadable_frames_again(scene, tmp_path):
    """Issue 28: on resume a 0-byte or garbage frame counted as done, then --video failed
    naming neither and left its temporary .mp4 behind."""
    pattern = tmp_path / "f_%02d.png"
    assert cli("animate", scene, "--turntable", 3, "-o", pattern).returncode == 0
    good = {k: png(tmp_path / f"f_{k:02d}.png") for k in range(3)}
    (tmp_path / "f_01.png").write_bytes(b"")
    (tmp_path / "f_02.png").write_bytes(b"not a png")
    r = cli("animate", scene, "--turntable", 3, "-o", pattern, "--video", tmp_path / "t.mp4")
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"{tmp_path / 'f_01.png'} is not a readable 32 x 32 image; rendering it again" in r.stderr
    for k in range(3):
        np.testing.assert_array_equal(png(tmp_path / f"f_{k:02d}.png"), good[k])
    import imageio_ffmpeg
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "t.mp4"))
    next(reader)
    assert sum(1 for _ in reader) == 3
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".preint-")]


def test_a_failing_frame_is_reported_and_the_rest_go_on(scene, tmp_path, monkeypatch):
    import preint_cli
    real = preint_cli.write_image

    def flaky(img, path):
        if path.endswith("f_01.png"):
            raise RuntimeError("disk full (injected)")
        real(img, path)
    monkeypatch.setattr(preint_cli.animate, "write_image", flaky)
    rc = preint_cli.main(["animate", str(scene), "--turntable", "3", "-o", str(tmp_path / "f_%02d.png")])
    assert rc == 2
    assert (tmp_path / "f_00.png").exists() and (tmp_path / "f_02.png").exists()
    assert not (tmp_path / "f_01.png").exists()


def test_a_folder_that_cannot_be_written_is_one_line(scene, tmp_path, monkeypatch, capsys):
    """Issue 28: a read-only or full output folder gave one error line per frame; now up
    front (tried, not read off the permission bits, which root passes), or at the first
    frame that fails once the folder stops taking files."""
    import preint_cli
    if preint_cli.unwritable("/sys") is None:
        pytest.skip("/sys is writable here")
    r = cli("animate", scene, "--turntable", 3, "-o", "/sys/f_%02d.png")
    assert r.returncode == 2 and r.stderr.startswith("preint: error: -o: cannot write into /sys (")
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    real = preint_cli.write_image
    full = {}

    def filling(img, path):
        if path.endswith("f_01.png"):
            full["now"] = True
            raise RuntimeError("No space left on device (injected)")
        real(img, path)
    monkeypatch.setattr(preint_cli.animate, "write_image", filling)
    monkeypatch.setattr(preint_cli.animate, "unwritable", lambda folder: "No space left on device" if full else None)
    rc = preint_cli.main(["animate", str(scene), "--turntable", "4", "-o", str(tmp_path / "f_%02d.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "animate: stopped at frame 1: cannot write into the frames' folder (No space left on device)" \
        in err, err
    assert (tmp_path / "f_00.png").exists() and not (tmp_path / "f_02.png").exists()


def test_camera_path(scene, tmp_path):
    poses = [{"origin": [0.5, -1.5, 2], "target": [0.5, 0.5, 0.5], "up": [0, 0, 1]},
             {"origin": [2.5, 0.5, 0.5], "target": [0.5, 0.5, 0.5], "up": [0, 0, 1]}]
    (tmp_path / "path.json").write_text(json.dumps(poses))
    r = cli("animate", scene, "--camera-path", tmp_path / "path.json", "-o", tmp_path / "c_%d.exr")
    assert r.returncode == 0, r.stderr[-2000:]
    assert np.abs(exr(tmp_path / "c_0.exr") - exr(tmp_path / "c_1.exr")).max() > 1e-2


def test_tf_sweep_frames_equal_renders_of_the_blended_tfs(scene, tmp_path):
    """--tf-sweep A B --frames 3: frame 0 is A, frame 2 is B, frame 1 the TF halfway,
    written out by hand on the union of the two TFs' control points."""
    a = {"points": [0, 1], "color": [[1, 0.5, 0.2], [0.2, 0.5, 1]], "extinction": [0, 8]}
    b = {"points": [0, 0.5, 1], "color": [[0, 0, 0], [1, 1, 1], [0, 1, 0]], "extinction": [2, 6, 1]}
    mid = {"points": [0, 0.5, 1], "color": [[0.5, 0.25, 0.1], [0.8, 0.75, 0.8], [0.1, 0.75, 0.5]],
           "extinction": [1, 5, 4.5]}
    for name, tf in (("a", a), ("b", b), ("mid", mid)):
        (tmp_path / f"{name}.json").write_text(json.dumps(tf))
        (tmp_path / f"scene_{name}.xml").write_text(scene.read_text().replace('"tf.json"', f'"{name}.json"'))
    r = cli("animate", scene, "--tf-sweep", tmp_path / "a.json", tmp_path / "b.json", "--frames", 3,
            "-o", tmp_path / "f_%02d.exr")
    assert r.returncode == 0, r.stderr[-2000:]
    for k, name in enumerate(("a", "mid", "b")):
        assert cli("render", tmp_path / f"scene_{name}.xml", "-o", tmp_path / f"{name}.exr").returncode == 0
        np.testing.assert_allclose(exr(tmp_path / f"f_{k:02d}.exr"), exr(tmp_path / f"{name}.exr"), atol=1e-6)
    assert np.abs(exr(tmp_path / "f_00.exr") - exr(tmp_path / "f_02.exr")).max() > 1e-2


def test_tf_blend_is_exact_between_control_points():
    from preint.tf import TransferFunction
    rng = np.random.default_rng(3)
    a = TransferFunction(np.sort(rng.random(5)), rng.random((5, 3)), rng.random(5) * 9)
    b = TransferFunction(np.sort(rng.random(7)), rng.random((7, 3)), rng.random(7) * 9)
    m = a.blend(b, 0.3)
    s = np.linspace(0, 1, 1001)
    for c in range(3):
        np.testing.assert_allclose(np.interp(s, m.points, m.color[:, c]),
                                   0.7 * np.interp(s, a.points, a.color[:, c]) + 0.3 * np.interp(s, b.points, b.color[:, c]),
                                   atol=1e-12)
    np.testing.assert_allclose(np.interp(s, m.points, m.extinction),
                               0.7 * np.interp(s, a.points, a.extinction) + 0.3 * np.interp(s, b.points, b.extinction),
                               atol=1e-12)


@pytest.mark.parametrize("args,match", [
    (["--turntable", "0"], r"--turntable: frames must lie in \[1, 100000\], got 0"),
    ([], r"animate: give one of --turntable N, --camera-path PATH.json or --tf-sweep"),
    (["--tf-sweep", "tf.json"], r"--tf-sweep: needs at least two TF files \(keyframes\), got 1"),
    (["--tf-sweep", "tf.json", "nope.json"], r"--tf-sweep: file not found: nope.json"),
    (["--tf-sweep", "tf.json", "tf.json", "--frames", "1"], r"--frames: must lie in \[2, 100000\], got 1"),
    (["--turntable", "3", "--frames", "4"], r"--frames: only with --tf-sweep"),
    (["--turntable", "3", "--video", "x.gif"], r"--video: must end in .mp4, .mkv or .mov"),
    (["--turntable", "3", "--fps", "0"], r"--fps: must lie in \(0, 240\]"),
])
def test_bad_animate_input(scene, tmp_path, args, match):
    import re
    r = cli("animate", scene, "-o", tmp_path / "f_%02d.png", *args, cwd=tmp_path)
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not list(tmp_path.glob("f_*"))


def test_pattern_needs_a_frame_field(scene, tmp_path):
    r = cli("animate", scene, "--turntable", 2, "-o", tmp_path / "same.png")
    assert r.returncode == 2 and "needs one integer field such as %04d" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"origin": [0, 0, 1], "target": [0, 0, 0], "up": [0, 0, 1]}]))
    r = cli("animate", scene, "--camera-path", bad, "-o", tmp_path / "f_%02d.png")
    assert r.returncode == 2 and "pose 0: 'up' is zero or parallel to the view direction" in r.stderr


def test_frames_on_two_dask_workers_equal_one_process(scene, tmp_path):
    """A LocalCluster of two worker processes, each loading the scene once: the frames are
    bit for bit those of the single-process run."""
    pytest.importorskip("dask.distributed")
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    assert cli("animate", scene, "--turntable", 5, "-o", one / "f_%02d.exr").returncode == 0
    r = cli("animate", scene, "--turntable", 5, "-o", two / "f_%02d.exr", "--workers", 2)
    assert r.returncode == 0, r.stderr[-2000:]
    for k in range(5):
        np.testing.assert_array_equal(exr(two / f"f_{k:02d}.exr"), exr(one / f"f_{k:02d}.exr"))


@pytest.mark.parametrize("args,match", [
    (["--workers", "0"], r"--workers: must lie in \[1, 256\], got 0"),
    (["--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "3"],
     r"--scheduler: (cannot reach tcp://127.0.0.1:9|tcp://127.0.0.1:9 did not answer as a Dask scheduler within 3 s)"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], r"--workers and --scheduler: give one"),
])
def test_bad_cluster_input(scene, tmp_path, args, match):
    import re
    pytest.importorskip("dask.distributed")
    r = cli("animate", scene, "--turntable", 2, "-o", tmp_path / "f_%02d.png", *args)
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr[-2000:]
    assert len(r.stderr.strip().splitlines()) == 1 and not list(tmp_path.glob("f_*"))


@pytest.mark.parametrize("speaks, match", [
    (b"", r"did not answer as a Dask scheduler within 2 s"),                    # accepts, never speaks
    (b"\xff" * 64, r"is not a Dask scheduler \(it answered \w+\)"),          # garbage
    ((3 << 30).to_bytes(8, "little"), r"did not answer as a Dask scheduler within 2 s"),   # a 3 GiB frame, stalled
])
def test_a_scheduler_that_does_not_speak_dask_fails_in_one_line(scene, tmp_path, speaks, match):
    """Issue 28: a server that accepts and never speaks kept animate waiting (300 s and more);
    garbage made Dask read a frame length and run out of memory."""
    import re
    import socket
    import threading
    import time
    pytest.importorskip("dask.distributed")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    conns = []

    def serve():
        while True:
            try:
                c, _ = server.accept()
            except OSError:
                return
            conns.append(c)
            if speaks:
                c.sendall(speaks)
    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    start = time.monotonic()
    r = cli("animate", scene, "--turntable", 2, "-o", tmp_path / "f_%02d.png", "--scheduler", address,
            "--connect-timeout", 2)
    took = time.monotonic() - start
    server.close()
    for c in conns:
        c.close()
    assert r.returncode == 2 and re.search(match, r.stderr), r.stderr[-2000:]
    assert len(r.stderr.strip().splitlines()) == 1 and not list(tmp_path.glob("f_*"))
    assert took < 30
    r = cli("animate", scene, "--turntable", 2, "-o", tmp_path / "f_%02d.png", "--scheduler", "")
    assert r.returncode == 2 and "--scheduler: empty address" in r.stderr


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_progress_in_chunks_leaves_the_image_unchanged(tmp_path, rfilter):
    """A long render with a progress callback is marched in lane chunks: the fractions rise
    to 1 and the image is the same bits as one wavefront's (jitter on, 4 spp) with a box
    filter; the Gaussian sums a pixel's samples by parallel atomics, whose order differs
    between any two runs (the last bit)."""
    import preint  # noqa: F401
    np.save(tmp_path / "v.npy", np.random.default_rng(0).random((24, 24, 24)).astype(np.float32))
    (tmp_path / "tf.json").write_text(json.dumps({"points": [0, 1], "color": [[1, 0.5, 0.2], [0.2, 0.5, 1]],
                                                  "extinction": [0, 8]}))
    xml = scene_xml(integrator='<boolean name="jitter" value="true"/>').replace(
        '<integer name="height" value="$res"/>', f'<integer name="height" value="$res"/><rfilter type="{rfilter}"/>')
    (tmp_path / "s.xml").write_text(xml)
    sc = mi.load_file(str(tmp_path / "s.xml"), res="64", spp="4", step="0.5")
    one = np.array(mi.render(sc, seed=3))
    fractions = []
    integrator = sc.integrator()
    integrator.progress = fractions.append
    integrator.PROGRESS_WORK, integrator.PROGRESS_CHUNK = 1 << 12, 1 << 18
    chunked = np.array(mi.render(sc, seed=3))
    assert len(fractions) >= 4 and fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    if rfilter == "box":
        np.testing.assert_array_equal(chunked, one)
    else:
        np.testing.assert_allclose(chunked, one, rtol=2e-6, atol=1e-7)


def test_camera_paths_that_block_or_lie_are_refused(tmp_path):
    """Issue 28: a FIFO (it would block), coordinates given as strings, nesting deeper than
    Python's recursion, a coordinate beyond float32's range: one line each, naming the
    flag and the pose."""
    from preint_cli import UsageError, camera_path
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    pose = {"origin": [2, 0, 0], "target": [0, 0, 0], "up": [0, 0, 1]}
    cases = {"fifo": (fifo, "--camera-path: {} is not a regular file".format(fifo)),
             "strings": ([dict(pose, origin=["2", "0", "0"])], "--camera-path: pose 0: 'origin' must hold numbers"),
             "deep": ("[" * 100000 + "]" * 100000, "is nested too deeply"),
             "huge": ([dict(pose, origin=[1e39, 0, 0])],
                      "--camera-path: pose 0: 'origin' must be three finite numbers, at most 1e+30 in magnitude"),
             "same": ([dict(pose, target=[2, 0, 0])],
                      "--camera-path: pose 0: 'origin' and 'target' are the same point (no view direction)"),
             "up": ([dict(pose, up=[0, 0, 0])], "--camera-path: pose 0: 'up' is zero or parallel to the view")}
    for name, (content, message) in cases.items():
        path = content if name == "fifo" else tmp_path / f"{name}.json"
        if name != "fifo":
            path.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(UsageError) as e:
            camera_path(str(path))
        assert message in str(e.value), (name, str(e.value))
    (tmp_path / "ok.json").write_text(json.dumps([pose]))
    assert len(camera_path(str(tmp_path / "ok.json"))) == 1


def test_a_broken_video_encoder_is_refused_before_any_frame(scene, tmp_path):
    """imageio-ffmpeg's ffmpeg (IMAGEIO_FFMPEG_EXE) that does not run as ffmpeg: one line
    naming --video and the encoder, before any frame renders (it was 'IndexError: list index
    out of range' after all of them)."""
    import os
    fake = tmp_path / "ffmpeg"
    fake.write_text("#!/bin/sh\nexit 0\n")
    fake.chmod(0o755)
    r = subprocess.run([sys.executable, "-m", "preint_cli", "animate", str(scene), "--turntable", "2", "-o",
                        str(tmp_path / "f" / "f_%02d.png"), "--video", str(tmp_path / "t.mp4")],
                       capture_output=True, text=True, timeout=300, env=dict(os.environ, IMAGEIO_FFMPEG_EXE=str(fake)))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and f"--video: the encoder {fake}" in lines[0], r.stderr
    assert "IndexError" not in r.stderr and not (tmp_path / "f").exists()
