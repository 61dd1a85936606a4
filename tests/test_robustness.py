"""Every bad or extreme input of tests/robustness_cases.py through `preint render`: the exit
status and the one line naming the culprit, no traceback, no output, bounded time and memory."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

import robustness_cases as rc
from robustness_cases import limited

TIME_LIMIT = 120


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("robustness")
    rc.setup(str(d))
    return d



def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "preint_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=TIME_LIMIT, preexec_fn=limited, cwd=cwd)


@pytest.mark.parametrize("case", rc.CASES, ids=[c[0] for c in rc.CASES])
def test_case(folder, case):
    name, _, scene, args, status, pattern = case
    out = folder / f"{name}.png"
    r = run_cli("render", rc.scene_path(str(folder), scene), "-o", out, *args)
    assert r.returncode == status, (r.returncode, r.stderr[-2000:])
    text = r.stderr + r.stdout
    assert "Traceback" not in text
    import re
    assert re.search(pattern, text), text[-2000:]
    if status == 2:
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("preint: error: "), r.stderr
        assert not out.exists()
    else:
        assert "Warning" not in r.stderr, r.stderr          # nothing leaks (numpy warnings)
    assert not [p for p in os.listdir(folder) if p.startswith(".preint-")]


SLOW_WRITE = textwrap.dedent("""
    import sys, time
    from preint_cli import run_interruptible, write_atomic
    def slow(tmp):
        open(tmp, "w").write("partial")
        print("writing", flush=True)
        time.sleep(60)
    sys.exit(run_interruptible(lambda: write_atomic(sys.argv[1], slow)))
""")


@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_while_writing_leaves_nothing(tmp_path, sig, status):
    out = tmp_path / "o.png"
    p = subprocess.Popen([sys.executable, "-c", SLOW_WRITE, str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "writing"
    t = time.perf_counter()
    p.send_signal(sig)
    _, err = p.communicate(timeout=10)
    assert p.returncode == status and time.perf_counter() - t < 3
    assert err.strip() == f"preint: interrupted by {signal.Signals(sig).name}, nothing written"
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_a_long_render(folder, tmp_path, sig, status):
    """A render of minutes stops within a few seconds of the signal."""
    out = tmp_path / "big.exr"
    p = subprocess.Popen([sys.executable, "-m", "preint_cli", "render", str(folder / "scene.xml"), "-o", str(out),
                          "-D", "res=2048", "-D", "step=0.004", "-D", "spp=8"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3)
    assert p.poll() is None                   # still rendering
    t = time.perf_counter()
    p.send_signal(sig)
    _, err = p.communicate(timeout=20)
    assert p.returncode == status and time.perf_counter() - t < 3
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == []


def test_stale_temp_files_are_swept(folder, tmp_path):
    """A temporary output of a run killed by SIGKILL (its pid gone) is removed by the next run."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".preint-{dead.pid}-abc.png"
    stale.write_text("partial")
    live = tmp_path / f".preint-{os.getpid()}-abc.png"        # a running process's: kept
    live.write_text("in flight")
    r = run_cli("render", folder / "scene.xml", "-o", tmp_path / "o.png")
    assert r.returncode == 0, r.stderr
    assert not stale.exists() and live.exists()


def test_compare_reports_non_finite_pixels(tmp_path):
    """A NaN pixel is reported (count, where), exit 2, JSON valid; two all-NaN images are
    not 'identical'."""
    import json

    import mitsuba as mi
    import numpy as np
    good = np.full((4, 5, 3), 0.25, np.float32)
    bad = good.copy()
    bad[2, 3] = np.nan
    bad[1, 4, 0] = np.inf
    mi.Bitmap(good).write(str(tmp_path / "good.exr"))
    mi.Bitmap(bad).write(str(tmp_path / "bad.exr"))
    mi.Bitmap(np.full((4, 5, 3), np.nan, np.float32)).write(str(tmp_path / "nan.exr"))
    r = run_cli("compare", tmp_path / "bad.exr", tmp_path / "good.exr", "--json", tmp_path / "r.json")
    assert r.returncode == 2
    assert r.stderr.strip() == (f"preint: error: compare: test image {tmp_path / 'bad.exr'} has 2 non-finite "
                                f"pixel(s), the first at x=4, y=1")
    doc = json.loads((tmp_path / "r.json").read_text())          # strict JSON: no bare NaN
    assert doc["non_finite"]["test"]["non_finite_pixels"] == 2 and "reference" not in doc["non_finite"]
    assert doc["non_finite"]["test"]["first"] == [4, 1] and "rmse" not in doc
    r = run_cli("compare", tmp_path / "nan.exr", tmp_path / "nan.exr")
    assert r.returncode == 2 and "has 20 non-finite pixel(s)" in r.stderr
    r = run_cli("compare", tmp_path / "good.exr", tmp_path / "good.exr", "--json", tmp_path / "same.json")
    assert r.returncode == 0, r.stderr
    same = json.loads((tmp_path / "same.json").read_text())
    assert same["rmse"] == 0 and same["psnr"] is None            # inf PSNR is null, not Infinity


def test_smallest_step_stays_accurate(tmp_path):
    """At the smallest step allowed (1/256 voxel) float32 compositing has not drifted: a
    homogeneous slab matches its closed form to 1e-4 in every mode but preint_nosa (first
    order in kappa d by design); below it, step_size is refused (the cases above)."""
    import numpy as np

    from helpers import MODES, ortho_z, preint_integrator, render, scene, write_tf
    from preint.integrator import MIN_STEP
    np.save(tmp_path / "c.npy", np.full((16, 16, 16), 0.5, np.float32))
    tf = write_tf(tmp_path / "tf.json", [0, 1], [[1, 0.5, 0.2]] * 2, [3, 3])
    exact = 1 - np.exp(-3.0)
    for mode in MODES:
        if mode == "preint_nosa":
            continue
        img = render(scene(tmp_path / "c.npy", tf, preint_integrator(mode, MIN_STEP, ert_threshold=0.0),
                           sensor=ortho_z(4), bg=0.0))
        assert abs(img[2, 2, 0] / exact - 1) < 1e-4, (mode, img[2, 2, 0])


def test_degenerate_camera_from_python(tmp_path):
    """look_at with up parallel to the view gives NaN rays silently in Python (XML refuses
    it): the render refuses them, naming the sensor, instead of reading out of bounds."""
    import mitsuba as mi
    import numpy as np

    from helpers import perspective, preint_integrator, scene, write_tf
    np.save(tmp_path / "v.npy", np.full((4, 4, 4), 0.5, np.float32))
    tf = write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [1, 1])
    cam = perspective(4, origin=(0.5, 0.5, 3.0), target=(0.5, 0.5, 0.0), up=(0, 0, 1))
    sc = scene(tmp_path / "v.npy", tf, preint_integrator("preint", jitter=True), sensor=cam)
    with pytest.raises(Exception) as info:
        mi.render(sc)
    e = info.value
    while e is not None and type(e).__name__ != "PreintError":
        e = e.__cause__ or e.__context__
    assert e is not None and "the camera's rays are NaN or infinite" in str(e) and str(e).startswith("sensor: "), str(e)
