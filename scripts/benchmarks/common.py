"""What every benchmark case shares: the variant and Dr.Jit's kernel history (set on import),
timing (interleaved A B A B, medians, compile time apart), the scenes and the CT head's view,
and the registry entry a case family gives each case (``Case``: its run, its rows of the
summary table, its plot)."""
import os
import statistics
import sys
import time
from typing import Callable, NamedTuple, Optional

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
sys.path.insert(0, os.path.join(ROOT, "scripts"))  # baseline_marcher, readme_block beside bench.py

import mitsuba as mi  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import drjit as dr  # noqa: E402

dr.set_flag(dr.JitFlag.KernelHistory, True)

import preint  # noqa: E402,F401  (registers the plugins)
from preint.tf import TransferFunction  # noqa: E402


class Case(NamedTuple):
    """A benchmark case: ``run(ctx)`` -> its JSON result; ``rows(result)`` -> the summary
    table's lines; ``plot(result, plt, out)`` -> the plot files it wrote into ``out``."""
    run: Callable
    rows: Optional[Callable] = None
    plot: Optional[Callable] = None


def yes(ok):
    return "yes" if ok else "**no**"


def save_plot(fig, out, name):
    """A case's figure written into ``out`` as ``name``: the list of files its plot made."""
    fig.tight_layout()
    fig.savefig(os.path.join(out, name), dpi=110)
    return [name]


T4 = mi.ScalarTransform4f


UNIT_CUBE = T4().translate([0.5, 0.5, 0.5]) @ T4().scale(0.5)


SMOOTH = dict(points=[0, 0.3, 0.45, 0.6, 0.8, 1.0],
              color=[[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]],
              extinction=[0, 2, 8, 3, 12, 12])


def log(msg):
    print(msg, flush=True)


def timed(fn):
    """Wall seconds of one call, with the JIT's compile and kernel time from its history."""
    dr.kernel_history()  # clear
    dr.sync_thread()
    t = time.perf_counter()
    fn()
    dr.sync_thread()
    wall = time.perf_counter() - t
    hist = dr.kernel_history()
    compile_ms = sum(h.get("codegen_time", 0) + h.get("backend_time", 0) for h in hist)
    run_ms = sum(h.get("execution_time", 0) for h in hist)
    return wall, compile_ms / 1e3, run_ms / 1e3


def interleaved(cases, reps):
    """{name: stats} for callables timed A B A B ... after one warm-up each."""
    first = {name: timed(fn) for name, fn in cases.items()}
    walls = {name: [] for name in cases}
    runs = {name: [] for name in cases}
    for _ in range(reps):
        for name, fn in cases.items():
            w, _, r = timed(fn)
            walls[name].append(w)
            runs[name].append(r)
    return {name: {"median_s": statistics.median(walls[name]), "all_s": walls[name],
                   "kernel_median_s": statistics.median(runs[name]),
                   "first_call_s": first[name][0], "first_call_compile_s": first[name][1]}
            for name in cases}


def write_tf(path, points, color, extinction):
    return TransferFunction(points, color, extinction).save(path)


def make_scene(volume, tf, integrator, res, sensor="ortho", medium=None, box=None, emitters=None):
    if sensor == "ortho":   # looking down -z, covering the unit square exactly
        sensor = {"type": "orthographic",
                  "to_world": T4().look_at(origin=[0.5, 0.5, 3], target=[0.5, 0.5, 0], up=[0, 1, 0])
                  @ T4().scale([0.5, 0.5, 1])}
    sensor = dict(sensor, sampler={"type": "stratified", "sample_count": 1, "jitter": False},
                  film={"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}})
    med = {"type": "tfmedium", "filename": volume}
    if tf is not None:             # None: the medium names a library preset (tf_preset)
        med["transfer_function"] = tf
    med.update(medium or {})
    cube = UNIT_CUBE if box is None else T4().scale(list(box)) @ UNIT_CUBE
    return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor,
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3, 0.3, 0.3]}},
                         "cube": {"type": "cube", "to_world": cube, "bsdf": {"type": "null"}, "interior": med},
                         **(emitters or {})})


def baseline_frame(case, sc, med, table=None):
    """A frame of the minimal marcher (``scripts/baseline_marcher.py``) over the scene's rays
    that hit the box, as a callable: post (one fetch and one 256-entry TF read a step), or the
    2-D ``table`` (preint); the step is the medium's voxel.  The marcher reads s from a
    float32 texture's one channel (a byte layout's texels are q, and 16-bit ones two
    channels: texture.py): another layout stops ``case``."""
    import drjit as dr
    from baseline_marcher import march
    from preint import references, tables
    if med.field.layout != "float32":
        raise SystemExit(f"{case}: the baseline marcher needs float32 texels, the volume has {med.field.layout}")
    tf_tex = mi.Texture1f(mi.TensorXf(tables.get_table("tf", med.tf, 256)))
    o, w, _ = references.camera_rays(sc)
    t0, t1 = references.box_interval(o, w)
    hit = t1 > t0
    O = mi.Point3f(*[o[hit, k].astype(np.float32) for k in range(3)])
    W = mi.Vector3f(*[w[hit, k].astype(np.float32) for k in range(3)])
    T0, T1 = mi.Float(t0[hit].astype(np.float32)), mi.Float(t1[hit].astype(np.float32))
    return lambda: dr.eval(*march(med.s_tex, tf_tex, O, W, T0, T1, med.voxel_size, 256, table))


def render(sc, **kw):
    return np.array(mi.render(sc, **kw), dtype=np.float64)


def preint_int(mode, step=1.0, **kw):
    d = {"type": "preint", "classification": mode, "step_size": float(step)}
    d.update(kw)
    return d


def medium_of(sc):
    from preint.scene import find_tfmedium
    return find_tfmedium(sc, "bench")


HEAD_BOX = (1.0, 1.0, 93 * 1.5 / (64 * 3.2))


HEAD_CAM = {"type": "perspective", "fov": 30,
            "to_world": T4().look_at(origin=[-1.3, -1.7, 0.1], target=[0.5, 0.5, 0.34], up=[0, 0, -1])}


KEY = "cube.interior_medium."      # the medium's parameters in mi.traverse


MODES = ("post", "pre", "preint", "preint_nosa", "preint_1d")


def head_scene(tf, integrator, res, sensor=HEAD_CAM, **medium):
    return make_scene(os.path.join(SHARED, "headsq.nrrd"), tf, integrator, res, sensor=sensor,
                      medium=dict({"bits": 12}, **medium), box=HEAD_BOX)
