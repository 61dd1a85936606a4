"""Benchmarks: throughput, VTK, equal quality, tables, volpath, ERT, ESS and scaling.

    python scripts/bench.py [--quick] [--only CASE ...] [--write]

Writes one JSON per case, plots and the summary table into a temporary folder, or with
``--write`` into results/bench/ and the README's performance block (each case's target is
stated once, in its JSON and the summary).  Every ratio is measured in this one run on this machine:
cases that are compared are interleaved (A B A B ...), timed with dr.sync_thread()
around the measured call after one warm-up call, and reported as medians.  JIT
compile time is taken from Dr.Jit's kernel history (codegen + backend) and reported
apart from run time.
"""
import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
OUT = os.path.join(ROOT, "results", "bench")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # baseline_marcher beside us

import mitsuba as mi  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import drjit as dr  # noqa: E402

dr.set_flag(dr.JitFlag.KernelHistory, True)

import preint  # noqa: E402,F401  (registers the plugins)
from preint import metrics, references, synthetic, tables  # noqa: E402
from preint.tf import TransferFunction  # noqa: E402

T4 = mi.ScalarTransform4f
UNIT_CUBE = T4().translate([0.5, 0.5, 0.5]) @ T4().scale(0.5)
SMOOTH = dict(points=[0, 0.3, 0.45, 0.6, 0.8, 1.0],
              color=[[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]],
              extinction=[0, 2, 8, 3, 12, 12])


def log(msg):
    print(msg, flush=True)


# -- timing ---------------------------------------------------------------------------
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


# -- scenes ---------------------------------------------------------------------------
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


# -- cases ----------------------------------------------------------------------------
def case_throughput(ctx):
    """Production integrator vs the minimal marcher: same volume, rays, step (post, preint)."""
    from baseline_marcher import march
    n_vox, res = ctx["ml_n"], ctx["res"]
    vol, tf = ctx["ml_path"], ctx["tf_smooth"]
    scenes = {m: make_scene(vol, tf, preint_int(m, 1.0, ert_threshold=0.0, empty_space_skipping=False), res)
              for m in ("post", "preint")}
    med = medium_of(scenes["post"])
    # the minimal marcher reads s from a float32 texture's one channel (a byte layout's
    # texels are q, and 16-bit ones two channels: texture.py)
    if med.field.layout != "float32":
        raise SystemExit(f"throughput: the baseline marcher needs float32 texels, {vol} has {med.field.layout}")
    n = 256
    tf_tex = mi.Texture1f(mi.TensorXf(tables.get_table("tf", med.tf, n)))
    d = med.voxel_size
    table = mi.Texture2f(mi.TensorXf(tables.get_table("full2d", med.tf, n, d)))
    o, w, _ = references.camera_rays(scenes["post"])
    t0, t1 = references.box_interval(o, w)
    O = mi.Point3f(*[o[:, k].astype(np.float32) for k in range(3)])
    Wd = mi.Vector3f(*[w[:, k].astype(np.float32) for k in range(3)])
    T0, T1 = mi.Float(t0.astype(np.float32)), mi.Float(t1.astype(np.float32))
    samples = float(np.sum(np.ceil((t1 - t0) / d - 1e-4)))

    def base(tab):
        return lambda: dr.eval(*march(med.s_tex, tf_tex, O, Wd, T0, T1, d, n, tab))

    cases = {"baseline_post": base(None), "preint_post": lambda: mi.render(scenes["post"]),
             "baseline_preint": base(table), "preint_preint": lambda: mi.render(scenes["preint"])}
    st = interleaved(cases, ctx["reps"])
    for s in st.values():
        s["Msamples_per_s"] = samples / s["median_s"] / 1e6
    ratios = {m: st["baseline_" + m]["median_s"] / st["preint_" + m]["median_s"] for m in ("post", "preint")}
    return {"volume": f"Marschner-Lobb {n_vox}^3", "pixels": f"{res}x{res}", "step_voxels": 1,
            "samples_per_frame": samples, "timings": st, "throughput_ratio_vs_baseline": ratios,
            "target": ">= 0.9 x the baseline", "pass": all(r >= 0.9 for r in ratios.values())}


def case_vtk(ctx):
    """VTK's vtkFixedPointVolumeRayCastMapper on the same volume, view and sample distance."""
    try:
        import vtk
        from vtk.util import numpy_support
    except ImportError:
        return {"skipped": "pip vtk is not installed (pip install -e .[bench])"}
    data = np.load(ctx["ml_path"])
    nz, ny, nx = data.shape
    res = ctx["res"]
    tf = TransferFunction(**SMOOTH)
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(1.0, 1.0, 1.0)
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(data.ravel(), deep=True, array_type=vtk.VTK_FLOAT))
    voxel = 1.0 / nx
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    for s, c, k in zip(tf.points, tf.color, tf.extinction):
        ctf.AddRGBPoint(float(s), *map(float, c))
        otf.AddPoint(float(s), float(1 - np.exp(-k * voxel)))   # opacity per voxel
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(1.0)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOff()
    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(1.0)
    mapper.SetImageSampleDistance(1.0)
    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    ren = vtk.vtkRenderer()
    ren.AddVolume(volume)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetSize(res, res)
    win.AddRenderer(ren)
    cam = ren.GetActiveCamera()
    c = ((nx - 1) / 2, (ny - 1) / 2, (nz - 1) / 2)
    cam.ParallelProjectionOn()
    cam.SetFocalPoint(*c)
    cam.SetPosition(c[0], c[1], c[2] + 3 * nz)
    cam.SetViewUp(0, 1, 0)
    cam.SetParallelScale(ny / 2)
    ren.ResetCameraClippingRange()
    sc = make_scene(ctx["ml_path"], ctx["tf_smooth"], preint_int("preint", 1.0), res)

    def vtk_frame():
        cam.Azimuth(1e-3)      # a new view each frame: nothing cached
        win.Render()

    st = interleaved({"vtk_fixed_point": vtk_frame, "preint": lambda: mi.render(sc)}, ctx["reps"])
    ratio = st["vtk_fixed_point"]["median_s"] / st["preint"]["median_s"]
    return {"volume": f"Marschner-Lobb {nx}^3", "pixels": f"{res}x{res}", "sample_distance_voxels": 1,
            "vtk_version": vtk.vtkVersion.GetVTKVersion(), "timings": st,
            "preint_speedup_over_vtk": ratio, "target": "faster per frame than VTK", "pass": ratio > 1.0}


WALNUT_BOX = (1.0, 96 / 128, 114 / 128)
WALNUT_CAM = {"type": "perspective", "fov": 35,
              "to_world": T4().look_at(origin=[2.1, -1.525, 1.345], target=[0.5, 0.375, 0.445], up=[0, 0, 1])}


def walnut_scene(tf, integrator, res, sensor=WALNUT_CAM):
    """The walnut CT (isotropic voxels), its 16-bit values mapped from [0, max] to [0, 1]."""
    return make_scene(os.path.join(SHARED, "walnut.nrrd"), tf, integrator, res, sensor=sensor,
                      medium={"range": "0 22526"}, box=WALNUT_BOX)


QUALITY_SUBJECTS = {"CT head": head_scene, "walnut": walnut_scene}
QUALITY_VIEWS = {"CT head": {"perspective": HEAD_CAM, "orthographic": "ortho"},
                 "walnut": {"perspective": WALNUT_CAM, "orthographic": "ortho"}}


#: The curves of the quality case: (classification, segments); "preint, cells" is the full
#: 2-D table with cell-aligned segments, "preint, cubic" with each cell piece taken as the
#: exact cubic's parts; "post, cubic" is post-classification with the same parts (the
#: lever is not pre-integration's alone: it is measured for post too)
QUALITY_CURVES = {"post": ("post", "even"), "pre": ("pre", "even"), "preint": ("preint", "even"),
                  "preint_nosa": ("preint_nosa", "even"), "preint_1d": ("preint_1d", "even"),
                  "preint, cells": ("preint", "cells"), "preint, cubic": ("preint", "cubic"),
                  "preint_1d, cubic": ("preint_1d", "cubic"), "post, cubic": ("post", "cubic")}
#: Steps below the curves' last that post alone is rendered at
POST_EXTRA_STEPS = (0.044, 0.03125, 0.022, 0.0156, 0.011, 0.0078, 0.0055, 1 / 256)
#: Candidates for "the best pre-integrated mode at its default step" (one voxel)
QUALITY_CANDIDATES = ("preint", "preint, cells", "preint, cubic", "preint_1d, cubic")


def fetches_per_ray(sc):
    """Mean volume fetches per ray that meets the volume (the integrator counts them)."""
    integrator = sc.integrator()
    integrator.count_fetches = True
    mi.render(sc)
    f = np.array(integrator.last_fetches)
    integrator.count_fetches = False
    return float(f[f > 0].mean())


def loglog_at(rows, x_key, y_key, y):
    """x where the curve (x, y) reaches y, by log-log interpolation between its points
    (rows ordered by falling error); None when it never does."""
    for a, b in zip(rows, rows[1:]):
        if a[y_key] >= y >= b[y_key]:
            f = np.log(a[y_key] / y) / np.log(a[y_key] / b[y_key])
            return float(np.exp(np.log(a[x_key]) + f * np.log(b[x_key] / a[x_key])))
    return None


def quality_subject(ctx, subject, view):
    """Equal quality on the comb TF over one real CT volume in one view: error-vs-step and
    error-vs-time curves of every mode (fetches per ray counted), and what post needs to
    reach the error of each pre-integrated candidate at one voxel: fetches per ray (read
    off post's curve) and time (paired, measured at the matching step)."""
    build = lambda tf, integrator, res: QUALITY_SUBJECTS[subject](tf, integrator, res, sensor=QUALITY_VIEWS[subject][view])
    res, res_t = ctx["quality_res"], ctx["res"]
    tf = os.path.join(ROOT, "scenes", "tf", "comb.json")
    log(f"  quality, {subject}, {view}: fine-step reference ...")
    # at most voxel/128, halved until the last halving changes it by < 2e-4 (second order:
    # its own error is about a third of that, below the 1e-4 the best modes reach)
    ref = references.fine_step_image(build(tf, preint_int("post"), res), tol=2e-4, h_max=1 / 128)
    steps = [4, 2.8, 2, 1.4, 1, 0.7, 0.5, 0.35, 0.25, 0.18, 0.125, 0.09, 0.0625]
    # 1-D tables at 4096 entries: at 1024 the N-entry TF's own error floors post and
    # preint_1d + cubic near 1.6e-4 on the CT head (at 4096 and 16384: 1.1e-4, the same);
    # the full 2-D table stays at 256^2 (its error at one voxel is the same at 1024^2 and
    # 4096^2: 0.0115, 0.0119, 0.0119 with cells on the CT head)
    size = lambda m: 256 if m == "preint" else 4096
    # early ray termination off: its cut (T < 1e-3 by default) leaves every mode 4.5e-4 from
    # the reference on the walnut (post at 1/128 voxel: 4.5e-4 with it, 1.0e-4 without), a
    # floor under the errors compared here (its own effect is the "ert" case)
    integ = lambda name, st: preint_int(QUALITY_CURVES[name][0], st, table_size=size(QUALITY_CURVES[name][0]),
                                        segments=QUALITY_CURVES[name][1], ert_threshold=0.0)
    curves = {m: [] for m in QUALITY_CURVES}
    for st in steps:   # the modes interleaved at each step, so their ratios share one moment
        timed_scenes = {m: build(tf, integ(m, st), res_t) for m in QUALITY_CURVES}
        stats = interleaved({m: (lambda sc: (lambda: mi.render(sc)))(sc) for m, sc in timed_scenes.items()},
                            max(2, ctx["reps"] // 2))
        for m in QUALITY_CURVES:
            sc = build(tf, integ(m, st), res)
            img = render(sc)
            curves[m].append({"step": st, "rel_rmse": metrics.rel_rmse(img, ref.image),
                              "fetches_per_ray": fetches_per_ray(sc),
                              "seconds": stats[m]["median_s"], "all_s": stats[m]["all_s"],
                              "kernel_s": stats[m]["kernel_median_s"]})
    # post alone a little further, so that it reaches what the best candidates reach at one
    # voxel (the reference's own error, the last halving's change, stays below those)
    for st in POST_EXTRA_STEPS:
        sc_t = build(tf, integ("post", st), res_t)
        stats = interleaved({"post": lambda: mi.render(sc_t)}, max(2, ctx["reps"] // 2))
        sc = build(tf, integ("post", st), res)
        curves["post"].append({"step": st, "rel_rmse": metrics.rel_rmse(render(sc), ref.image),
                               "fetches_per_ray": fetches_per_ray(sc), "seconds": stats["post"]["median_s"],
                               "all_s": stats["post"]["all_s"], "kernel_s": stats["post"]["kernel_median_s"]})
    post = curves["post"]
    out = {"scene": f"{subject} ({view}) with the comb TF (scenes/tf/comb.json), table_size 256 for the "
                    "2-D table, 4096 for the 1-D ones, early ray termination off",
           "pixels": f"{res}x{res}", "timed_pixels": f"{res_t}x{res_t}",
           "reference": f"fine-step quadrature, voxel/{1 / ref.h_voxels:.0f} (last halving changed it by {ref.change:.1e})",
           "curves": curves, "candidates": {}}
    for name in QUALITY_CANDIDATES:
        e = next(r for r in curves[name] if r["step"] == 1)
        c = {"at_1_voxel": e, "post_step": loglog_at(post, "step", "rel_rmse", e["rel_rmse"]),
             "post_fetches": loglog_at(post, "fetches_per_ray", "rel_rmse", e["rel_rmse"])}
        if c["post_step"] is not None:
            # the time ratio measured directly: post at the matching step against the
            # candidate at one voxel, interleaved (not read off two curves)
            pair = interleaved({
                "post": (lambda sc: (lambda: mi.render(sc)))(build(tf, integ("post", c["post_step"]), res_t)),
                name: (lambda sc: (lambda: mi.render(sc)))(build(tf, integ(name, 1.0), res_t))}, 2 * ctx["reps"])
            c.update(fetch_ratio=c["post_fetches"] / e["fetches_per_ray"], paired_timings=pair,
                     time_ratio=pair["post"]["median_s"] / pair[name]["median_s"])
        out["candidates"][name] = c
    done = {k: v for k, v in out["candidates"].items() if "fetch_ratio" in v}
    if done:
        best = max(done, key=lambda k: done[k]["fetch_ratio"])
        out.update(best=best, fetch_ratio=done[best]["fetch_ratio"], time_ratio=done[best]["time_ratio"])
        out["pass"] = out["fetch_ratio"] >= 4.0 and out["time_ratio"] >= 2.5
    else:
        out["pass"] = False
    log(f"  quality, {subject}, {view}: done")
    return out


def case_quality(ctx):
    """Equal quality on a high-frequency TF over two real CT volumes, each in a perspective
    and an orthographic (axis-aligned, down -z) view: the CT head (voxels 3.2 x 3.2 x 1.5 mm;
    one step unit is the shortest edge, and fetches are counted, so the count does not depend
    on that choice) and the walnut (isotropic).  The error is measured at ``quality_res`` (the
    fine-step reference is numpy), frame times at the benchmark's ``res`` with the same
    camera and steps: at small frames the per-frame overhead, not the samples, would decide
    the time."""
    subjects = {f"{name}, {view}": quality_subject(ctx, name, view)
                for name in QUALITY_SUBJECTS for view in QUALITY_VIEWS[name]}
    return {"subjects": subjects, "target": "post needs >= 4x the volume fetches per ray and >= 2.5x the "
                                            "time (paired) of the best pre-integrated mode at 1 voxel",
            "pass": all(r["pass"] for r in subjects.values())}


def case_cubic_parts(ctx):
    """segments="cubic": error and frame time of preint_1d at one voxel against the number of
    linear parts a cell piece is pre-integrated as (the integrator's ``cubic_parts`` property), walnut
    in perspective, comb TF, early ray termination off; the frames interleaved."""
    from preint.integrator import CUBIC_PARTS
    tf = os.path.join(ROOT, "scenes", "tf", "comb.json")
    res = ctx["quality_res"] // 2
    ref = references.fine_step_image(walnut_scene(tf, preint_int("post"), res), tol=2e-4, h_max=1 / 128)
    rows, timed_scenes = {}, {}
    for K in (2, 4, 8, 16):
        integ = preint_int("preint_1d", 1.0, table_size=4096, segments="cubic", ert_threshold=0.0, cubic_parts=K)
        rows[str(K)] = {"rel_rmse": metrics.rel_rmse(render(walnut_scene(tf, integ, res)), ref.image)}
        timed_scenes[str(K)] = walnut_scene(tf, integ, ctx["res"])
    st = interleaved({k: (lambda sc: (lambda: mi.render(sc)))(sc) for k, sc in timed_scenes.items()}, ctx["reps"])
    for k in rows:
        rows[k].update(seconds=st[k]["median_s"], timings=st[k])
    return {"scene": "walnut, perspective, comb TF, preint_1d + segments=cubic at 1 voxel, table 4096, ERT off",
            "pixels": f"{res}x{res} (error), {ctx['res']}x{ctx['res']} (time)", "default": CUBIC_PARTS, "parts": rows}


def case_tables(ctx):
    """Build time and memory of every table kind for N up to 4096."""
    tf = TransferFunction(**SMOOTH)
    d = 1.0 / 256
    builders = {"full2d": lambda n: tables.full2d_table(tf, n, d),
                "nosa2d": lambda n: tables.nosa2d_table(tf, n, d),
                "nosa (1-D integral functions)": lambda n: tables.nosa_table(tf, n),
                "mean1d (1-D arithmetic mean)": lambda n: tables.mean1d_table(tf, n, d)}
    rows = []
    for n in (256, 512, 1024, 2048, 4096):
        for kind, build in builders.items():
            reps = 2 if (n >= 2048 and "2d" in kind) else ctx["reps"] + 2
            build(n)  # warm-up (Dr.Jit traces and compiles the 2-D builder once per N)
            times = []
            for _ in range(reps):
                t = time.perf_counter()
                build(n)
                dr.sync_thread()
                times.append(time.perf_counter() - t)
            nbytes = tables.table_bytes("full2d" if "2d" in kind else "tf", n)
            rows.append({"kind": kind, "N": n, "median_ms": 1e3 * statistics.median(times),
                         "bytes": nbytes})
    get = lambda k, n: next(r["median_ms"] for r in rows if r["kind"] == k and r["N"] == n)
    checks = {"full2d 256^2 < 10 ms": get("full2d", 256) < 10, "full2d 1024^2 < 200 ms": get("full2d", 1024) < 200,
              "1-D tables at 4096 < 1 ms": max(get("nosa (1-D integral functions)", 4096),
                                               get("mean1d (1-D arithmetic mean)", 4096)) < 1}
    return {"rows": rows, "checks": checks, "pass": all(checks.values())}


def case_volpath(ctx):
    """Mitsuba's volpath for the same transmittance image to 1 % relative RMSE."""
    res = ctx["quality_res"]
    tf = os.path.join(ROOT, "scenes", "tf", "ct_skin_bone.json")
    sc = head_scene(tf, preint_int("preint", 1.0, emission=False), res)
    spp0 = 64
    t = time.perf_counter()
    vp, se = references.volpath_image(sc, spp0, seed=7)
    dr.sync_thread()
    t_vp = time.perf_counter() - t
    noise = float(np.sqrt(np.mean(se ** 2)) / np.sqrt(np.mean(vp ** 2)))
    spp_1pc = spp0 * (noise / 0.01) ** 2
    t_1pc = t_vp * spp_1pc / spp0
    st = interleaved({"preint": lambda: mi.render(sc)}, ctx["reps"])["preint"]
    return {"pixels": f"{res}x{res}", "volpath_spp_measured": spp0, "volpath_seconds_measured": t_vp,
            "volpath_rel_noise_measured": noise, "volpath_spp_for_1pc": spp_1pc,
            "volpath_seconds_for_1pc (extrapolated, noise ~ 1/sqrt(spp))": t_1pc,
            "preint_seconds": st["median_s"], "preint_speedup": t_1pc / st["median_s"]}


def case_ert(ctx):
    """Early ray termination on an opaque TF."""
    tmp = ctx["tmp"]
    tf = write_tf(os.path.join(tmp, "opaque.json"), [0, 0.2, 0.3, 1], [[1, 0.8, 0.6]] * 4, [0, 0, 60, 80])
    res = ctx["res"]
    on = head_scene(tf, preint_int("preint", 1.0, ert_threshold=1e-3, empty_space_skipping=False), res)
    off = head_scene(tf, preint_int("preint", 1.0, ert_threshold=0.0, empty_space_skipping=False), res)
    st = interleaved({"ert_on": lambda: mi.render(on), "ert_off": lambda: mi.render(off)}, ctx["reps"])
    diff = float(np.abs(render(on) - render(off)).max())
    return {"pixels": f"{res}x{res}", "timings": st, "speedup": st["ert_off"]["median_s"] / st["ert_on"]["median_s"],
            "max_abs_image_change": diff, "bound": "<= 1e-3 x the brightest radiance behind the cut"}


def case_ess(ctx):
    """Empty-space skipping on the CT head with a bone-only TF (and an all-empty TF: the
    most skipping can give at this size), at two image sizes."""
    tmp = ctx["tmp"]
    bone = write_tf(os.path.join(tmp, "bone.json"), [0, 0.4, 0.5, 1], [[1, 0.95, 0.85]] * 4, [0, 0, 30, 40])
    empty = write_tf(os.path.join(tmp, "empty.json"), [0, 1], [[1, 1, 1]] * 2, [0, 0])
    out = {"target": ">= 3x, image unchanged to 1e-4", "runs": {}}
    for label, tf in (("bone-only TF", bone), ("all-empty TF", empty)):
        for res in (ctx["res"], 2 * ctx["res"]):
            on = head_scene(tf, preint_int("preint", 1.0, empty_space_skipping=True), res)
            off = head_scene(tf, preint_int("preint", 1.0, empty_space_skipping=False), res)
            st = interleaved({"ess_on": lambda: mi.render(on), "ess_off": lambda: mi.render(off)}, 2 * ctx["reps"])
            diff = float(np.abs(render(on) - render(off)).max())
            out["macro_cell_voxels_xyz"] = list(on.integrator().grid.block)   # the default (auto)
            out["runs"][f"{label}, {res}x{res}"] = {
                "timings": st, "max_abs_image_change": diff,
                "frame_speedup": st["ess_off"]["median_s"] / st["ess_on"]["median_s"],
                "kernel_speedup": st["ess_off"]["kernel_median_s"] / max(st["ess_on"]["kernel_median_s"], 1e-9)}
    main = out["runs"][f"bone-only TF, {ctx['res']}x{ctx['res']}"]
    out["speedup"] = main["frame_speedup"]
    out["max_abs_image_change"] = max(r["max_abs_image_change"] for r in out["runs"].values())
    out["pass"] = out["speedup"] >= 3 and out["max_abs_image_change"] <= 1e-4
    return out


def case_ess_auto(ctx):
    """Automatic empty-space skipping (the default): on a volume with nothing empty for the TF
    it must cost <= 3 % over skipping off; on the bone-only CT head it must keep skipping's
    gain (>= 3x over off)."""
    rng = np.random.default_rng(0)
    path = os.path.join(ctx["tmp"], "blocks128.npy")     # CT-like blocks, every value in the TF
    v = np.kron(rng.random((32, 32, 32)), np.ones((4, 4, 4)))
    np.save(path, (0.3 + 0.4 * v).astype(np.float32))
    bone = write_tf(os.path.join(ctx["tmp"], "bone.json"), [0, 0.4, 0.5, 1], [[1, 0.95, 0.85]] * 4, [0, 0, 30, 40])
    runs = {}
    for label, mk, res in (
            ("dense (128^3 blocks, smooth TF)", lambda **kw: make_scene(path, ctx["tf_smooth"], preint_int("preint", 1.0, **kw), 384), 384),
            ("bone-only CT head", lambda **kw: head_scene(bone, preint_int("preint", 1.0, **kw), ctx["res"]), ctx["res"])):
        scs = {"default": mk(), "off": mk(empty_space_skipping=False), "on": mk(empty_space_skipping=True)}
        st = interleaved({k: (lambda s=s: mi.render(s)) for k, s in scs.items()}, 2 * ctx["reps"])
        runs[label] = {"pixels": f"{res}x{res}", "timings": st,
                       "default_uses_skipping": bool(scs["default"].integrator().use_grid),
                       "empty_fraction": scs["default"].integrator().grid.empty_fraction,
                       "default_over_off": st["default"]["median_s"] / st["off"]["median_s"],
                       "off_over_default": st["off"]["median_s"] / st["default"]["median_s"]}
    dense, head = runs["dense (128^3 blocks, smooth TF)"], runs["bone-only CT head"]
    checks = {"dense: default <= 1.03x skipping off": dense["default_over_off"] <= 1.03,
              "bone-only head: default >= 3x skipping off": head["off_over_default"] >= 3.0}
    return {"runs": runs, "checks": checks, "pass": all(checks.values())}


def load_base(tree):
    """The package of another checkout (``--base TREE``), imported as ``preint_base`` beside
    this one.  Importing it registers its plugins: scenes loaded then are its own."""
    import importlib.util
    pkg = os.path.join(os.path.abspath(tree), "plugins", "preint")
    if not os.path.isfile(os.path.join(pkg, "__init__.py")):
        raise SystemExit(f"--base: no package at {pkg}")
    spec = importlib.util.spec_from_file_location("preint_base", os.path.join(pkg, "__init__.py"),
                                                  submodule_search_locations=[pkg])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["preint_base"] = mod
    spec.loader.exec_module(mod)
    return mod


def register_this_tree():
    from preint import integrator, medium
    mi.register_integrator("preint", lambda props: integrator.PreintIntegrator(props))
    mi.register_medium("tfmedium", lambda props: medium.TFMedium(props))


def against_base_once(ctx, tree):
    """One process's rows of ``against_base``: {scene: {this_s, base_s, ratio, same_bits}}."""
    res = ctx["res"]
    rng = np.random.default_rng(0)
    blocks = os.path.join(ctx["tmp"], "blocks128.npy")      # as ess_auto's
    np.save(blocks, (0.3 + 0.4 * np.kron(rng.random((32, 32, 32)), np.ones((4, 4, 4)))).astype(np.float32))
    bone = write_tf(os.path.join(ctx["tmp"], "bone.json"), [0, 0.4, 0.5, 1], [[1, 0.95, 0.85]] * 4, [0, 0, 30, 40])
    ml, smooth = ctx["ml_path"], ctx["tf_smooth"]
    plain = dict(ert_threshold=0.0, empty_space_skipping=False)
    sun = {"type": "directional", "direction": [0.3, 0.5, -0.8], "irradiance": {"type": "rgb", "value": [2.0] * 3}}
    builders = {
        "throughput post": lambda: make_scene(ml, smooth, preint_int("post", 1.0, **plain), res),
        "throughput preint": lambda: make_scene(ml, smooth, preint_int("preint", 1.0, **plain), res),
        "ess_auto dense, default": lambda: make_scene(blocks, smooth, preint_int("preint", 1.0), 384),
        "cells preint": lambda: make_scene(ml, smooth, preint_int("preint", 1.0, segments="cells", **plain), res),
        "cubic preint_1d": lambda: make_scene(ml, smooth, preint_int("preint_1d", 1.0, segments="cubic", **plain), res),
        "lit preint": lambda: make_scene(ml, smooth, preint_int("preint", 1.0, shading="phong", **plain), res,
                                         emitters={"sun": sun}),
    }
    if os.path.isfile(os.path.join(SHARED, "headsq.nrrd")):
        builders["ess_auto bone-only head, default"] = lambda: head_scene(bone, preint_int("preint", 1.0), res)
    this = {k: b() for k, b in builders.items()}
    load_base(tree)
    base = {k: b() for k, b in builders.items()}
    register_this_tree()
    rows = {}
    for k in builders:
        same = bool(np.array_equal(render(this[k]), render(base[k])))
        st = interleaved({"this": lambda sc=this[k]: mi.render(sc), "base": lambda sc=base[k]: mi.render(sc)},
                         2 * ctx["reps"])
        rows[k] = {"this_s": st["this"]["median_s"], "base_s": st["base"]["median_s"],
                   "ratio": st["this"]["median_s"] / st["base"]["median_s"], "same_bits": same}
    return rows


WARM_FRAMES = """
import sys, time
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import drjit as dr
t = time.perf_counter()
import preint
sys.path.insert(0, sys.argv[1])
import bench
sc = bench.make_scene(sys.argv[2], sys.argv[3], bench.preint_int("preint"), 512)
times = [time.perf_counter() - t]
for _ in range(3):
    t = time.perf_counter()
    mi.render(sc)
    dr.sync_thread()
    times.append(time.perf_counter() - t)
print(" ".join(repr(x) for x in times))
"""


def case_warm_frames(ctx):
    """What "warm" means: the first frames of a process compile their kernels (Dr.Jit keeps
    them in its disk cache, so a later process compiles less).  Two fresh processes one after
    the other, each loading the scene and rendering three frames (ML 256^3, 512^2, defaults)."""
    import subprocess
    runs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", WARM_FRAMES, os.path.dirname(os.path.abspath(__file__)),
                            ctx["ml_path"], ctx["tf_smooth"]], capture_output=True, text=True, timeout=1800)
        if r.returncode:
            raise SystemExit(f"warm_frames: {r.stderr.strip().splitlines()[-1:]}")
        load, *frames = (float(x) for x in r.stdout.strip().splitlines()[-1].split())
        runs.append({"load_s": load, "frames_s": frames})
        log(f"  warm frames: load {load:.2f} s, frames {', '.join(f'{x:.3f}' for x in frames)} s")
    return {"scene": f"Marschner-Lobb {ctx['ml_n']}^3, {ctx['res']}x{ctx['res']}, preint defaults",
            "first_process": runs[0], "second_process": runs[1]}


#: Processes of against_base: a frame's time here depends on where its volume landed in
#: memory by up to +-20 % for post (measured: this tree against itself 0.94x and 1.00x in two
#: processes), so each ratio is the median over processes, each of interleaved frames
AGAINST_BASE_PROCESSES = 5


def case_against_base(ctx):
    """This tree's integrator against another commit's (``--base TREE``, e.g. a ``git
    worktree`` of it), both in one process, frames interleaved: the scenes of
    ``throughput`` and ``ess_auto`` (and a cells, a cubic and a lit one); per scene the
    median over AGAINST_BASE_PROCESSES processes of the ratio this / base of median frame
    times, and whether the two images are the same bits."""
    import subprocess
    if not ctx.get("base"):
        return {"skipped": "give --base TREE (a checkout of the commit to compare with)"}
    runs = []
    for _ in range(AGAINST_BASE_PROCESSES):
        cmd = [sys.executable, os.path.abspath(__file__), "--against-once", ctx["base"]] + \
            (["--quick"] if ctx["res"] < 512 else [])
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if r.returncode:
            raise SystemExit(f"against_base: {r.stderr.strip().splitlines()[-1:]}")
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    rows = {}
    for k in runs[0]:
        ratios = [run[k]["ratio"] for run in runs]
        rows[k] = {"ratio": statistics.median(ratios), "ratios": ratios,
                   "same_bits": all(run[k]["same_bits"] for run in runs),
                   "this_s": statistics.median(run[k]["this_s"] for run in runs),
                   "base_s": statistics.median(run[k]["base_s"] for run in runs)}
        log(f"  against base: {k}: {rows[k]['ratio']:.3f}x (processes {', '.join(f'{x:.3f}' for x in ratios)}), "
            f"same bits {rows[k]['same_bits']}")
    timed_rows = [k for k in rows if k.startswith(("throughput", "ess_auto"))]
    checks = {"throughput and ess_auto within 3 %": all(abs(rows[k]["ratio"] - 1.0) <= 0.03 for k in timed_rows),
              "every image the same bits": all(r["same_bits"] for r in rows.values())}
    commit = subprocess.run(["git", "-C", ctx["base"], "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "?"
    return {"base": os.path.abspath(ctx["base"]), "base_commit": commit,
            "pixels": f"{ctx['res']}x{ctx['res']} (dense: 384x384)",
            "processes": AGAINST_BASE_PROCESSES, "rows": rows, "checks": checks, "pass": all(checks.values())}


def case_big_volumes(ctx):
    """Memory and time of 128^3 .. 1024^3 volumes (Marschner-Lobb as uint8 and uint16 .npy),
    each in a process of its own (peak RSS is per process): load, first and warm 256^2 frame."""
    import subprocess
    folder = os.path.join(ROOT, "scenes", "generated")
    sizes = (64, 128) if ctx["res"] < 512 else (128, 256, 512, 1024)
    rows = []
    runs = [(n, dtype, "preint") for n in sizes for dtype in ("uint8", "uint16")] + [(sizes[-2], "uint16", "pre")]
    for n, dtype, mode in runs:
        r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bigvol.py"), str(n), dtype, folder, mode],
                           capture_output=True, text=True, timeout=1800)
        if r.returncode:
            rows.append({"n": n, "dtype": dtype, "classification": mode, "error": r.stderr.strip().splitlines()[-1:]})
            continue
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        log(f"  big volumes: {rows[-1]}")
    get = lambda n, dt, mode="preint": next((x for x in rows if x["n"] == n and x["dtype"] == dt and "error" not in x
                                             and x.get("classification", "preint") == mode), None)
    checks = {}
    if get(512, "uint16"):
        r = get(512, "uint16")
        checks["512^3 uint16 loaded in <= 3 s"] = r["load_s"] <= 3.0
        checks["512^3 uint16 peak RSS <= 2.5 GiB"] = r["peak_rss_gib"] <= 2.5
        checks["512^3 uint16 first frame <= warm + 2 s"] = r["first_frame_s"] <= r["warm_frame_s"] + 2.0
    if get(1024, "uint8"):
        checks["1024^3 uint8 renders with peak RSS <= 8 GiB"] = get(1024, "uint8")["peak_rss_gib"] <= 8.0
    if get(512, "uint16", "pre"):
        r = get(512, "uint16", "pre")
        checks["512^3 pre set-up (first frame - warm) <= 5 s"] = r["first_frame_s"] - r["warm_frame_s"] <= 5.0
    return {"rows": rows, "checks": checks, "pass": bool(checks) and all(checks.values())}


def case_turntable(ctx):
    """A 36-frame CT-head turntable at 512^2 through `preint animate`: one process against
    two Dask workers on this (2-core) machine; wall time of the whole command, start-up and
    scene loading included, and frames bit for bit the same."""
    import subprocess
    import shutil
    n, res = (6, 128) if ctx["res"] < 512 else (36, ctx["res"])
    scene = os.path.join(ROOT, "scenes", "headsq.xml")
    out = {}
    for label, extra in (("one process", []), ("two Dask workers", ["--workers", "2"])):
        folder = os.path.join(ctx["tmp"], label.replace(" ", "_"))
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "preint_cli", "animate", scene, "--turntable", str(n),
                            "-o", os.path.join(folder, "f_%03d.exr"), "-D", f"res={res}",
                            "-D", f"volume={os.path.join(SHARED, 'headsq.nrrd')}", *extra],
                           capture_output=True, text=True, timeout=1800)
        wall = time.perf_counter() - t
        out[label] = {"seconds": wall, "frames_per_second": n / wall, "rc": r.returncode,
                      "stderr_tail": r.stderr.strip().splitlines()[-1:] if r.returncode else []}
    a, b = (os.path.join(ctx["tmp"], k.replace(" ", "_")) for k in out)
    same = all(np.array_equal(np.array(mi.Bitmap(os.path.join(a, f"f_{k:03d}.exr"))),
                              np.array(mi.Bitmap(os.path.join(b, f"f_{k:03d}.exr")))) for k in range(n))
    return {"frames": n, "pixels": f"{res}x{res}", "runs": out, "frames_identical": same,
            "speedup_two_workers": out["one process"]["seconds"] / out["two Dask workers"]["seconds"]}


def case_scaling(ctx):
    """Frame time against pixels, step count and volume size (post and preint)."""
    rows = []
    vol128 = ctx["ml_paths"][128]
    for mode in ("post", "preint"):
        integ = lambda st: preint_int(mode, st, ert_threshold=0.0, empty_space_skipping=False)
        for res in (128, 256, 512):
            sc = make_scene(vol128, ctx["tf_smooth"], integ(1.0), res)
            rows.append(dict(mode=mode, axis="pixels", x=res * res, **_t(sc, ctx)))
        for st in (2.0, 1.0, 0.5, 0.25):
            sc = make_scene(vol128, ctx["tf_smooth"], integ(st), 256)
            rows.append(dict(mode=mode, axis="steps per ray", x=128 / st, **_t(sc, ctx)))
        for n, path in sorted(ctx["ml_paths"].items()):
            sc = make_scene(path, ctx["tf_smooth"], integ(1.0), 256)
            rows.append(dict(mode=mode, axis="volume edge (voxels)", x=n, **_t(sc, ctx)))
    return {"rows": rows}


def case_tf_edit(ctx):
    """Scene parameters: a TF edit (a comb peak moved: colour and extinction) + params.update()
    + render, against a plain frame, every mode, tables 256 and 1024 (CT head, 512^2); the
    4096^2 full table rebuilt; a new volume of the same shape through params."""
    from preint.tf import TransferFunction as TF
    res = ctx["res"]
    tf_path = os.path.join(ROOT, "scenes", "tf", "comb.json")
    base = TF.from_json(tf_path)
    key = "cube.interior_medium."
    rows = []
    built = []                       # (kind, bytes) of every table built during the edits
    real_get = tables.get_table

    def counting_get(kind, *a, **kw):
        t = real_get(kind, *a, **kw)
        built.append((kind, int(np.asarray(t).nbytes)))
        return t
    for n in (None, 256, 1024):      # None: the exact TF (the default), no table
        for mode in ("post", "pre", "preint", "preint_nosa", "preint_1d"):
            sc = head_scene(tf_path, preint_int(mode, 1.0, **({} if n is None else {"table_size": n})), res)
            params = mi.traverse(sc)
            frame = [0]

            def edit(kind):
                # "peaks": every inner control point moves, as a TF editor's drag does (new
                # tables, new empty cells); "colour": a colour change (new tables only)
                frame[0] += 1
                shift = 0.002 * (1 + frame[0] % 7)
                if kind == "peaks":
                    pts = base.points.copy()
                    pts[1:-1] = np.clip(pts[1:-1] + shift, 1e-6, 1 - 1e-6)
                    params[key + "tf_points"] = mi.TensorXf(pts.astype(np.float32))
                else:
                    params[key + "tf_color"] = mi.TensorXf((base.color * (1 - shift)).astype(np.float32))
                params.update()
                mi.render(sc)
            mi.render(sc)
            del built[:]
            tables.get_table = counting_get
            try:
                st = interleaved({"frame": lambda: mi.render(sc), "peaks": lambda: edit("peaks"),
                                  "colour": lambda: edit("colour")}, 2 * ctx["reps"])
            finally:
                tables.get_table = real_get
            largest = max([b for _, b in built], default=0) if n is None else None
            for kind in ("peaks", "colour"):
                rows.append({"mode": mode, "table_size": n or "exact", "edit": kind, "frame_s": st["frame"]["median_s"],
                             "edit_s": st[kind]["median_s"], "ratio": st[kind]["median_s"] / st["frame"]["median_s"],
                             "largest_table_built_bytes": largest})
    # the largest full table: rebuilt after a TF change
    times = []
    for k in range(3):
        tf = base.scaled(1.0 + 0.1 * k)
        t = time.perf_counter()
        tables.full2d_table(tf, 4096, 1.0 / 256)
        dr.sync_thread()
        times.append(time.perf_counter() - t)
    t4096 = statistics.median(times)
    # a new volume of the same shape through params: grid build + frame
    sc = head_scene(tf_path, preint_int("preint", 1.0), res)
    params = mi.traverse(sc)
    s0 = np.array(params[key + "data"])
    versions = [mi.TensorXf(np.clip(s0 * (1.0 + 0.01 * k), 0, 1).astype(np.float32)) for k in range(1, 4)]
    from preint.macrogrid import MacroGrid, blocks_for
    med = medium_of(sc)
    block = blocks_for(med.voxel_edges, None, med.scalar.shape)
    counter = [0]

    def new_volume():
        counter[0] += 1
        params[key + "data"] = versions[counter[0] % len(versions)]
        params.update()
        mi.render(sc)
    mi.render(sc)
    positive = sc.integrator().classifiers.current[1].positive_bins

    def grid_build():      # min/max per cell, then its empty cubes for the TF
        MacroGrid(med.scalar, block).classify(positive)
    st = interleaved({"frame": lambda: mi.render(sc), "new_volume": new_volume,
                      "grid_build": grid_build}, ctx["reps"])
    vol_ratio = st["new_volume"]["median_s"] / (2 * st["frame"]["median_s"] + st["grid_build"]["median_s"])
    get = lambda n: max(r["ratio"] for r in rows if r["table_size"] == n)
    exact_built = max(r["largest_table_built_bytes"] for r in rows if r["table_size"] == "exact")
    checks = {"TF edit <= 1.05x a frame with the exact TF, the default (every mode, both edits)": get("exact") <= 1.05,
              "no table over 1 MiB built per edit with the exact TF": exact_built <= 2**20,
              "TF edit <= 1.3x a frame at table 256 (every mode, both edits)": get(256) <= 1.3,
              "TF edit <= 2x a frame at table 1024 (every mode, both edits)": get(1024) <= 2.0,
              "4096^2 full table rebuilt <= 0.6 s": t4096 <= 0.6,
              "new volume <= 2x a frame + the grid build": vol_ratio <= 1.0}
    return {"pixels": f"{res}x{res}", "rows": rows, "full2d_4096_rebuild_s": t4096,
            "new_volume": {"timings": st, "ratio_to_2_frames_plus_grid": vol_ratio},
            "checks": checks, "pass": all(checks.values())}


#: The narrow-peak TF of the defaults case: five hat peaks 0.004-0.005 wide whose control
#: points lie off any power-of-two grid (seeded), zero extinction between them
def narrow_peaks_tf(path, seed=24):
    rng = np.random.default_rng(seed)
    pts, col, ext = [0.0], [[0, 0, 0]], [0.0]
    centres = np.sort(rng.uniform(0.12, 0.6, 5))
    for i, c in enumerate(centres):
        w = rng.uniform(0.004, 0.005)
        pts += [c - w / 2, c, c + w / 2]
        col += [[0, 0, 0], list(rng.uniform(0.2, 1.0, 3)), [0, 0, 0]]
        ext += [0.0, 60.0, 0.0]
    pts += [1.0]
    col += [[0, 0, 0]]
    ext += [0.0]
    return write_tf(path, pts, col, ext)


#: post's steps in the defaults case (down to 1/64 voxel, the issue's bound)
DEFAULTS_POST_STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625)
#: today's default before issue 24 (the full 2-D table, automatic size, even segments)
OLD_DEFAULT = {"tf_eval": "table", "segments": "even"}


def case_defaults(ctx):
    """Issue 24: what a user who sets nothing gets (``{"type": "preint"}``: the exact TF, full
    pre-integration, cubic cell pieces at one voxel), against post-classification (exact TF)
    down to 1/64 voxel and against the old default (2-D table, even segments): error against
    a fine-step reference, fetches per ray, and paired frame times; the narrow-peak TF at one
    and a quarter voxel; frame times on a dense volume, unlit and lit."""
    # errors at 64^2 (eight fine-step references, ~1 min each here), times at the bench's 512^2
    res, res_t = min(ctx["quality_res"], 64), ctx["res"]
    comb = os.path.join(ROOT, "scenes", "tf", "comb.json")
    peaks = narrow_peaks_tf(os.path.join(ctx["tmp"], "narrow_peaks.json"))
    defaults = lambda **kw: dict({"type": "preint"}, **kw)
    out = {"subjects": {}, "peaks": {}}
    for subject in QUALITY_SUBJECTS:
        for view in QUALITY_VIEWS[subject]:
            build = lambda tf, integ, r: QUALITY_SUBJECTS[subject](tf, integ, r, sensor=QUALITY_VIEWS[subject][view])
            name = f"{subject}, {view}"
            log(f"  defaults, {name}: references ...")
            ref = references.fine_step_image(build(comb, preint_int("post"), res), tol=2e-4, h_max=1 / 128)
            err = lambda integ, tf=comb, r=ref: metrics.rel_rmse(render(build(tf, integ, res)), r.image)
            row = {"reference": f"voxel/{1 / ref.h_voxels:.0f}, last halving {ref.change:.1e}"}
            # ERT off for the comparison (its cut at T < 1e-3 floors every mode near 4e-4 on the
            # walnut); the defaults' own error with it on is reported beside
            d_int = defaults(ert_threshold=0.0)
            row["default"] = {"rel_rmse": err(d_int), "rel_rmse_with_ert": err(defaults()),
                              "fetches_per_ray": fetches_per_ray(build(comb, d_int, res))}
            row["old_default"] = {"rel_rmse": err(defaults(ert_threshold=0.0, **OLD_DEFAULT))}
            post = []
            for st in DEFAULTS_POST_STEPS:
                integ = preint_int("post", st, segments="even", ert_threshold=0.0)
                post.append({"step": st, "rel_rmse": err(integ), "fetches_per_ray": fetches_per_ray(build(comb, integ, res))})
            row["post"] = post
            target = row["default"]["rel_rmse"]
            step = loglog_at(post, "step", "rel_rmse", target)
            reached = step is not None
            step = step if reached else DEFAULTS_POST_STEPS[-1]
            fetch = loglog_at(post, "fetches_per_ray", "rel_rmse", target) if reached else post[-1]["fetches_per_ray"]
            pair = interleaved({
                "post": (lambda sc: (lambda: mi.render(sc)))(build(comb, preint_int("post", step, segments="even",
                                                                                  ert_threshold=0.0), res_t)),
                "default": (lambda sc: (lambda: mi.render(sc)))(build(comb, d_int, res_t)),
                "old_default": (lambda sc: (lambda: mi.render(sc)))(build(comb, defaults(ert_threshold=0.0, **OLD_DEFAULT), res_t))},
                ctx["reps"])
            row.update(post_reaches=reached, post_step=step,
                       post_error_at_step=(target if reached else post[-1]["rel_rmse"]),
                       sample_ratio=fetch / row["default"]["fetches_per_ray"],
                       time_ratio=pair["post"]["median_s"] / pair["default"]["median_s"],
                       default_over_old_time=pair["default"]["median_s"] / pair["old_default"]["median_s"],
                       paired_timings=pair)
            row["pass"] = row["sample_ratio"] >= 8 and row["time_ratio"] >= 3
            out["subjects"][name] = row
            log(f"  defaults, {name}: default {target:.1e}, post {'reaches it at step %.3g' % step if reached else 'at 1/64: %.1e' % post[-1]['rel_rmse']}, "
                f"samples {row['sample_ratio']:.1f}x, time {row['time_ratio']:.2f}x")
            # the narrow peaks at one and a quarter voxel, against their own fine reference
            ref_p = references.fine_step_image(build(peaks, preint_int("post"), res), tol=2e-4, h_max=1 / 128)
            out["peaks"][name] = {
                "reference": f"voxel/{1 / ref_p.h_voxels:.0f}, last halving {ref_p.change:.1e}",
                "default_1": err(d_int, peaks, ref_p), "default_quarter": err(defaults(ert_threshold=0.0, step_size=0.25), peaks, ref_p),
                "old_default_1": err(defaults(ert_threshold=0.0, **OLD_DEFAULT), peaks, ref_p),
                "post_quarter": err(preint_int("post", 0.25, segments="even", ert_threshold=0.0), peaks, ref_p)}
    # frame time on a dense volume (Marschner-Lobb, smooth TF: nothing to skip), unlit and lit
    sun = {"sun": {"type": "directional", "direction": [0.3, 0.4, -1.0], "irradiance": {"type": "rgb", "value": [2.0] * 3}}}
    dense = {}
    for lit in (False, True):
        kw = {"shading": "phong"} if lit else {}
        mk = lambda integ: make_scene(ctx["ml_path"], ctx["tf_smooth"], integ, res_t, sensor=HEAD_CAM, emitters=sun if lit else None)
        st = interleaved({"default": (lambda sc: (lambda: mi.render(sc)))(mk(defaults(**kw))),
                          "old_default": (lambda sc: (lambda: mi.render(sc)))(mk(defaults(**OLD_DEFAULT, **kw)))}, ctx["reps"])
        dense["lit" if lit else "unlit"] = {"default_s": st["default"]["median_s"], "old_default_s": st["old_default"]["median_s"],
                                            "ratio": st["default"]["median_s"] / st["old_default"]["median_s"]}
    out["dense"] = {"scene": f"Marschner-Lobb {ctx['ml_n']}^3, smooth TF, {res_t}^2", **dense}
    out["pass"] = all(r["pass"] for r in out["subjects"].values()) and \
        all(p["default_1"] <= 1e-3 and p["default_quarter"] <= 3e-4 for p in out["peaks"].values())
    out["pixels"] = f"{res_t}x{res_t}"
    out["targets"] = ("post needs >= 8x the samples and >= 3x the time of the defaults (comb TF, ERT off; post "
                      "down to 1/64 voxel, the bound where it never gets there); narrow peaks <= 1e-3 at one voxel "
                      "and <= 3e-4 at a quarter")
    return out


def case_colormaps(ctx):
    """ParaView colour spaces against vtkColorTransferFunction itself (the bench extra's VTK):
    the largest colour difference over 4001 points per space and map (display values)."""
    try:
        import vtk
    except ImportError as e:
        return {"skipped": f"vtk not installed ({e}); pip install -e '.[bench]'", "pass": False}
    from preint import paraview
    rng = np.random.default_rng(11)
    maps = {"Cool to Warm (Moreland's endpoints)": [0, 0.2298, 0.2987, 0.7537, 1, 0.7057, 0.0156, 0.1502]}
    for k in range(3):
        xs = np.sort(np.concatenate([[0, 1], rng.random(3)]))
        maps[f"random palette {k}"] = [v for x in xs for v in (x, *rng.random(3))]
    setters = {"RGB": "SetColorSpaceToRGB", "HSV": "SetColorSpaceToHSV", "Lab": "SetColorSpaceToLab",
               "Diverging": "SetColorSpaceToDiverging", "Step": "SetColorSpaceToStep"}
    x = np.linspace(-0.05, 1.05, 4001)
    rows = []
    for log in (False, True):
        for space, setter in setters.items():
            for name, pts in maps.items():
                nodes = np.asarray(pts).reshape(-1, 4)
                pos = nodes[:, 0] + (1.0 if log else 0.0)     # log scale needs positive x
                ctf = vtk.vtkColorTransferFunction()
                getattr(ctf, setter)()
                if log:
                    ctf.SetScaleToLog10()
                for (r, g, b), xx in zip(nodes[:, 1:], pos):
                    ctf.AddRGBPoint(float(xx), float(r), float(g), float(b))
                xq = x + (1.0 if log else 0.0)
                ref = np.array([ctf.GetColor(float(v)) for v in xq])
                p, p_nodes = (np.log10(np.clip(xq, pos[0], pos[-1])), np.log10(pos)) if log else (xq, pos)
                ours = paraview.interpolate_colors(p, p_nodes, nodes[:, 1:], space)
                rows.append({"space": space, "map": name, "log_scale": log,
                             "max_abs_diff": float(np.abs(ours - ref).max())})
    worst = max(r["max_abs_diff"] for r in rows)
    return {"vtk_version": vtk.vtkVersion.GetVTKVersion(), "rows": rows, "max_abs_diff": worst,
            "target": "<= 1e-3", "pass": worst <= 1e-3}


def _t(sc, ctx):
    s = interleaved({"r": lambda: mi.render(sc)}, max(2, ctx["reps"] // 2))["r"]
    return {"median_s": s["median_s"], "first_call_compile_s": s["first_call_compile_s"]}


# VTK last: its offscreen renderer shares the process (Mesa's threads), nothing runs after it
def case_scattering(ctx):
    """Single scattering on the CT head (albedo 0.8, a directional light, emission off, black
    environment): the frame against an unlit one at 512^2 (shadow grid and shadow rays), and
    the time volpath (max_depth 2) needs for the same image to 1 % noise (extrapolated from its
    measured noise, ~ 1/sqrt(spp)), at ``quality_res``."""
    T = mi.ScalarTransform4f
    tf = os.path.join(ROOT, "scenes", "tf", "ct_skin_bone.json")

    def build(res, **integ):
        sc = mi.load_dict({
            "type": "scene", "integrator": {"type": "preint", "classification": "preint", **integ},
            "sensor": dict(HEAD_CAM, sampler={"type": "stratified", "sample_count": 1, "jitter": False},
                           film={"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}),
            "sun": {"type": "directional", "direction": [0.5, 0.8, -0.4], "irradiance": {"type": "rgb", "value": [2, 2, 2]}},
            "volume": {"type": "tfmedium", "filename": os.path.join(SHARED, "headsq.nrrd"), "transfer_function": tf,
                       "bits": 12},
            "cube": {"type": "cube", "to_world": T().scale(list(HEAD_BOX)) @ UNIT_CUBE, "bsdf": {"type": "null"},
                     "interior": {"type": "ref", "id": "volume"}}})
        params = mi.traverse(sc)
        params["volume.tf_albedo"] = mi.TensorXf(np.full(np.array(params["volume.tf_albedo"]).shape, 0.8, np.float32))
        params.update()
        return sc
    res = ctx["res"]
    scenes = {"unlit": build(res),
              "single, shadow grid": build(res, scattering="single", emission=False),
              "single, shadow rays": build(res, scattering="single", emission=False, shadows="rays")}
    stats = interleaved({k: (lambda sc: (lambda: mi.render(sc)))(sc) for k, sc in scenes.items()}, max(2, ctx["reps"] // 2))
    q = ctx["quality_res"]
    small = build(q, scattering="single", emission=False)
    img = render(small)
    t_pre = interleaved({"preint": lambda: mi.render(small)}, ctx["reps"])["preint"]["median_s"]
    spp0 = 64
    t = time.perf_counter()
    vp, se = references.mc_image(small, mi.load_dict({"type": "volpath", "max_depth": 2}), spp0, seed=7)
    dr.sync_thread()
    t_vp = time.perf_counter() - t
    lit = vp[..., :3].mean(-1) > 0.01
    noise = float(np.sqrt(np.mean(se[lit] ** 2)) / np.sqrt(np.mean(vp[lit] ** 2)))
    t_1pc = t_vp * (noise / 0.01) ** 2
    z = (img[..., :3] - vp[..., :3])[lit] / np.maximum(se[..., :3][lit], 1e-4)
    ratio = stats["single, shadow grid"]["median_s"] / stats["unlit"]["median_s"]
    speedup = t_1pc / t_pre
    return {"pixels": f"{res}x{res}", "timings": stats, "grid_over_unlit": ratio,
            "rays_over_unlit": stats["single, shadow rays"]["median_s"] / stats["unlit"]["median_s"],
            "volpath": {"pixels": f"{q}x{q}", "spp": spp0, "seconds": t_vp, "rel_noise": noise,
                        "seconds_for_1pc": t_1pc, "chi2_per_pixel_preint": float(np.mean(z ** 2))},
            "preint_seconds_small": t_pre, "speedup_over_volpath_1pc": speedup,
            "checks": {"single-scattering frame <= 8x unlit (512^2)": ratio <= 8.0,
                       "same image to 1 % noise >= 100x faster than volpath": speedup >= 100.0},
            "pass": ratio <= 8.0 and speedup >= 100.0}


def case_gradients(ctx):
    """Reverse-mode gradients (issue 13) on the CT head at one voxel, 256^2: one gradient
    (mi.render with the parameters, then dr.backward of an L2 loss, with respect to tf_color
    and tf_extinction) against the primal frame at the default settings, interleaved, every
    mode, the comb and a smooth TF; forward mode beside it; peak memory of each in a process
    of its own, at one and at a quarter voxel (the adjoint must not grow with the steps)."""
    import subprocess
    res = 64 if ctx["res"] < 512 else 256
    comb = os.path.join(ROOT, "scenes", "tf", "comb.json")
    keys = [KEY + "tf_color", KEY + "tf_extinction"]
    rows = []
    for tf_name, tf in (("comb", comb), ("smooth", ctx["tf_smooth"])):
        for mode in MODES:
            sc = head_scene(tf, preint_int(mode, 1.0), res)
            params = mi.traverse(sc)
            for k in keys:
                dr.enable_grad(params[k])
            params.update()

            def primal():
                dr.eval(mi.render(sc, spp=1, seed=0))

            def gradient():
                img = mi.render(sc, params, spp=1, seed=0)
                dr.backward(dr.mean(dr.square(img - 0.1), axis=None))
                dr.eval(*[dr.grad(params[k]) for k in keys])
                for k in keys:
                    dr.set_grad(params[k], 0.0)

            def forward():
                for k in keys:
                    dr.set_grad(params[k], 1.0)
                dr.eval(dr.forward_to(mi.render(sc, params, spp=1, seed=0)))

            st = interleaved({"primal": primal, "gradient": gradient, "forward": forward}, ctx["reps"])
            rows.append({"tf": tf_name, "mode": mode, "primal_s": st["primal"]["median_s"],
                         "gradient_s": st["gradient"]["median_s"], "forward_s": st["forward"]["median_s"],
                         "ratio": st["gradient"]["median_s"] / st["primal"]["median_s"],
                         "forward_ratio": st["forward"]["median_s"] / st["primal"]["median_s"]})
            log(f"  gradients: {rows[-1]}")
    memory = []
    for mode in ("post", "preint"):
        for step in (1.0, 0.25):
            for what in ("primal", "gradient"):
                r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "gradmem.py"), what, mode,
                                    str(step), comb, str(res)], capture_output=True, text=True, timeout=1800)
                if r.returncode:
                    memory.append({"what": what, "mode": mode, "step": step, "error": r.stderr.strip().splitlines()[-1:]})
                    continue
                memory.append(json.loads(r.stdout.strip().splitlines()[-1]))
                log(f"  gradient memory: {memory[-1]}")
    mem = lambda what, mode, step, k: next(m[k] for m in memory if m["what"] == what and m["mode"] == mode
                                             and m["step"] == step)
    mem_rows = []
    for mode in ("post", "preint"):
        for step in (1.0, 0.25):
            p_peak, g_peak = mem("primal", mode, step, "peak_gib"), mem("gradient", mode, step, "peak_gib")
            p_inc = p_peak - mem("primal", mode, step, "loaded_gib")
            g_inc = g_peak - mem("gradient", mode, step, "loaded_gib")
            mem_rows.append({"mode": mode, "step": step, "primal_peak_gib": p_peak, "gradient_peak_gib": g_peak,
                             "peak_ratio": g_peak / p_peak, "primal_above_scene_gib": p_inc,
                             "gradient_above_scene_gib": g_inc})
    worst = lambda tf: max(r["ratio"] for r in rows if r["tf"] == tf and r["mode"] != "pre")   # pre: reported
    g_inc = {(r["mode"], r["step"]): r["gradient_above_scene_gib"] for r in mem_rows}
    checks = {f"one gradient <= 4x the primal frame (CT head, {res}^2, one voxel, comb TF, every mode but pre)":
                  worst("comb") <= 4.0,
              "one gradient <= 4x the primal frame (smooth TF, every mode but pre)": worst("smooth") <= 4.0,
              "gradient peak RSS <= 3x the primal's (post, preint; steps 1 and 1/4)":
                  max(r["peak_ratio"] for r in mem_rows) <= 3.0,
              "gradient memory above the loaded scene <= 3x the primal's (post, preint; steps 1 and 1/4)":
                  all(r["gradient_above_scene_gib"] <= 3.0 * r["primal_above_scene_gib"] for r in mem_rows),
              "gradient memory above the scene at step 1/4 <= 1.25x that at step 1 (+ 50 MiB)":
                  all(g_inc[(m, 0.25)] <= 1.25 * g_inc[(m, 1.0)] + 0.05 for m in ("post", "preint"))}
    return {"pixels": f"{res}x{res}", "rows": rows, "memory": mem_rows, "checks": checks,
            "pass": all(checks.values())}


def case_volume_properties(ctx):
    """What ParaView's and Slicer's volume properties cost on the CT head, each against the
    default composite frame side by side (its TF: a bone ramp): the blend modes mip and
    average, a crop of half the box, one clip plane through the centre, a gradient opacity
    ramp, and Slicer's CT-Bone at its HU (rescale "1 -1024", the thinned preset)."""
    tmp, res = ctx["tmp"], ctx["res"]
    tf = write_tf(os.path.join(tmp, "bone_ramp.json"), [0, 0.3, 0.6, 1], [[0.9, 0.6, 0.4]] * 2 + [[1, 1, 0.9]] * 2,
                  [0, 0, 40, 60])
    scenes = {"composite": head_scene(tf, {"type": "preint"}, res),
              "mip": head_scene(tf, {"type": "preint", "blend": "mip"}, res),
              "average": head_scene(tf, {"type": "preint", "blend": "average"}, res),
              "crop (half the box)": head_scene(tf, {"type": "preint"}, res, crop="0 0 0 1 0.5 1"),
              "clip plane": head_scene(tf, {"type": "preint", "clip_planes": "1 0 0 -0.5"}, res),
              "gradient opacity": head_scene(tf, {"type": "preint"}, res, gradient_opacity="0 0.2 20 1"),
              "Slicer CT-Bone (HU)": head_scene(None, {"type": "preint"}, res, tf_preset="CT-Bone", rescale="1 -1024")}
    st = interleaved({k: (lambda sc=sc: mi.render(sc)) for k, sc in scenes.items()}, 3 * ctx["reps"])
    base = st["composite"]["median_s"]
    rows = [{"case": k, "median_s": v["median_s"], "vs_composite": v["median_s"] / base,
             "first_call_compile_s": v["first_call_compile_s"]} for k, v in st.items()]
    return {"pixels": f"{res}x{res}", "rows": rows, "timings": st}


def case_bricks(ctx):
    """Issue 27: a volume's texels in 1 or 2 bytes, and volumes as bricks on Dask workers;
    each measurement in a process of its own (peak RSS is per process), bigvol.py's
    Marschner-Lobb volumes, 256^2.  (1) 1024^3 uint8 in one process, bytes against float32
    texels (the layout before), A B A B; (2) 1024^3 float32 (4 GiB) as 8 bricks on two
    workers limited to 3 GiB, against one process; (3) 2048^3 uint8 (8 GiB) as 8 bricks on
    two workers limited to 5 GiB."""
    import subprocess
    folder = os.path.join(ROOT, "scenes", "generated")
    small = ctx["res"] < 512
    n1, n2 = (128, 256) if small else (1024, 2048)

    def run(script, *args):
        r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", script), *map(str, args)],
                           capture_output=True, text=True, timeout=3600)
        if r.returncode:
            return {"error": r.stderr.strip().splitlines()[-3:]}
        row = json.loads(r.stdout.strip().splitlines()[-1])
        log(f"  bricks: {script} {args[:2]}: {row}")
        return row
    one = {"bytes": [], "float32": []}
    for _ in range(2):
        for storage in ("auto", "float32"):
            one["bytes" if storage == "auto" else "float32"].append(run("bigvol.py", n1, "uint8", folder, "preint", storage))
    med = lambda rows, k: float(np.median([r[k] for r in rows if "error" not in r])) if all(
        "error" not in r for r in rows) else float("nan")
    ref_img, brick_img = os.path.join(folder, "ref_f32.npy"), os.path.join(folder, "bricks_f32.npy")
    f32_one = run("bigvol.py", n1, "float32", folder, "preint", "auto", ref_img)
    f32_bricks = run("brickvol.py", n1, "float32", folder, 2, 2, "3GiB", brick_img)
    diff = float(np.abs(np.load(ref_img) - np.load(brick_img)).max()) if "error" not in f32_bricks and \
        "error" not in f32_one else float("nan")
    gen = run("bigvol.py", n2, "uint8", folder, "write")
    u8_bricks = run("brickvol.py", n2, "uint8", folder, 2, 2, "5GiB") if "error" not in gen else gen
    summary = {
        "one_process_uint8": {"n": n1, "peak_rss_gib_bytes": med(one["bytes"], "peak_rss_gib"),
                              "peak_rss_gib_float32": med(one["float32"], "peak_rss_gib"),
                              "first_frame_s_bytes": med(one["bytes"], "first_frame_s"),
                              "first_frame_s_float32": med(one["float32"], "first_frame_s"),
                              "warm_frame_s_bytes": med(one["bytes"], "warm_frame_s"),
                              "warm_frame_s_float32": med(one["float32"], "warm_frame_s")},
        "float32_bricks": {"one_process": f32_one, "bricks": f32_bricks, "max_abs_diff": diff},
        "uint8_2048_bricks": u8_bricks}
    o = summary["one_process_uint8"]
    checks = {}
    if not small:
        checks["1024^3 uint8 one process: peak <= 2.5 GiB"] = o["peak_rss_gib_bytes"] <= 2.5
        checks["1024^3 uint8 first frame <= 1.3x float32 texels'"] = \
            o["first_frame_s_bytes"] <= 1.3 * o["first_frame_s_float32"]
        checks["4 GiB float32, 8 bricks, 2 workers: no worker above 3 GiB"] = "error" not in f32_bricks and \
            max(f32_bricks["worker_peak_rss_gib"]) <= 3.0
        checks["4 GiB float32 bricks = one process to 1e-5"] = diff <= 1e-5
        checks["2048^3 uint8 as bricks renders, workers within 24 GiB together"] = "error" not in u8_bricks and \
            sum(u8_bricks["worker_peak_rss_gib"]) + u8_bricks["client_peak_rss_gib"] <= 24.0
    return {"rows": one, **summary, "checks": checks, "pass": bool(checks) and all(checks.values())}


CASES = {"throughput": case_throughput, "defaults": case_defaults, "quality": case_quality, "cubic_parts": case_cubic_parts,
         "tables": case_tables,
         "volpath": case_volpath, "ert": case_ert, "ess": case_ess, "scaling": case_scaling,
         "tf_edit": case_tf_edit, "colormaps": case_colormaps, "ess_auto": case_ess_auto,
         "big_volumes": case_big_volumes, "turntable": case_turntable, "vtk": case_vtk,
         "scattering": case_scattering, "gradients": case_gradients, "against_base": case_against_base,
         "warm_frames": case_warm_frames, "volume_properties": case_volume_properties,
         "bricks": case_bricks}


# -- report ---------------------------------------------------------------------------
def plots(results):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    made = []
    subjects = results.get("quality", {}).get("subjects", {})
    if subjects:
        fig, ax = plt.subplots(len(subjects), 2, figsize=(10, 4 * len(subjects)), squeeze=False)
        for row, (subject, r) in zip(ax, subjects.items()):
            for mode, rows in r["curves"].items():
                row[0].loglog([x["step"] for x in rows], [x["rel_rmse"] for x in rows], "o-", label=mode, ms=3)
                row[1].loglog([x["seconds"] for x in rows], [x["rel_rmse"] for x in rows], "o-", label=mode, ms=3)
            row[0].set_xlabel("step [voxels]"), row[0].set_ylabel("relative RMSE vs fine-step reference")
            row[1].set_xlabel(f"frame time at {r['timed_pixels']} [s]"), row[1].set_ylabel("relative RMSE")
            row[0].invert_xaxis()
            row[0].legend(fontsize=8)
            row[0].set_title(f"{subject}, comb TF: error against step")
            row[1].set_title(f"{subject}, comb TF: error against time")
        fig.tight_layout()
        fig.savefig(os.path.join(OUT, "quality.png"), dpi=110)
        made.append("quality.png")
    if "scaling" in results:
        rows = results["scaling"]["rows"]
        axes = ["pixels", "steps per ray", "volume edge (voxels)"]
        fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
        for a, name in zip(ax, axes):
            for mode in ("post", "preint"):
                sel = [r for r in rows if r["axis"] == name and r["mode"] == mode]
                a.loglog([r["x"] for r in sel], [r["median_s"] for r in sel], "o-", label=mode)
            a.set_xlabel(name), a.set_ylabel("frame time [s]"), a.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(OUT, "scaling.png"), dpi=110)
        made.append("scaling.png")
    if "tables" in results:
        rows = results["tables"]["rows"]
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
        for kind in dict.fromkeys(r["kind"] for r in rows):
            sel = [r for r in rows if r["kind"] == kind]
            ax[0].loglog([r["N"] for r in sel], [r["median_ms"] for r in sel], "o-", label=kind)
            ax[1].loglog([r["N"] for r in sel], [r["bytes"] / 2**20 for r in sel], "o-", label=kind)
        ax[0].set_xlabel("N (entries per axis)"), ax[0].set_ylabel("build time [ms]"), ax[0].legend(fontsize=7)
        ax[1].set_xlabel("N"), ax[1].set_ylabel("memory [MiB]")
        fig.tight_layout()
        fig.savefig(os.path.join(OUT, "tables.png"), dpi=110)
        made.append("tables.png")
    rows = [r for r in results.get("big_volumes", {}).get("rows", []) if "error" not in r]
    if rows:
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
        for dtype in ("uint8", "uint16"):
            sel = sorted((r for r in rows if r["dtype"] == dtype and r.get("classification", "preint") == "preint"),
                         key=lambda r: r["n"])
            vox = [r["n"] ** 3 for r in sel]
            for key, style in (("load_s", "o-"), ("first_frame_s", "s--"), ("warm_frame_s", "^:")):
                ax[0].loglog(vox, [r[key] for r in sel], style, label=f"{dtype}: {key[:-2].replace('_', ' ')}")
            ax[1].loglog(vox, [r["peak_rss_gib"] for r in sel], "o-", label=f"{dtype}: peak RSS")
            ax[1].loglog(vox, [r["file_gib"] for r in sel], "x:", label=f"{dtype}: file")
        ax[0].set_xlabel("voxels"), ax[0].set_ylabel("seconds (256² frames)"), ax[0].legend(fontsize=7)
        ax[1].set_xlabel("voxels"), ax[1].set_ylabel("GiB"), ax[1].legend(fontsize=7)
        ax[0].set_title("big volumes: time"), ax[1].set_title("big volumes: memory (one process each)")
        fig.tight_layout()
        fig.savefig(os.path.join(OUT, "big_volumes.png"), dpi=110)
        made.append("big_volumes.png")
    return made


def summary(results, meta, readme=True):
    L = ["# Benchmarks", "",
         f"Generated by `python scripts/bench.py` on {meta['machine']} ({meta['cores']} cores), "
         f"{meta['date']}. Medians of interleaved runs after one warm-up; every ratio is measured "
         "side by side within one run of its case (`--only CASE` reruns one and keeps the others). "
         "Do not edit by hand.", "", "| case | measured | target | holds |", "|---|---|---|---|"]
    yes = lambda ok: "yes" if ok else "**no**"
    if "throughput" in results:
        r = results["throughput"]
        t = r["timings"]
        for m in ("post", "preint"):
            L.append(f"| throughput, {m} ({r['volume']}, {r['pixels']}, 1 sample/voxel) | "
                     f"{t['preint_' + m]['Msamples_per_s']:.0f} M samples/s vs baseline "
                     f"{t['baseline_' + m]['Msamples_per_s']:.0f}: {r['throughput_ratio_vs_baseline'][m]:.2f}x | "
                     f">= 0.9x | {yes(r['throughput_ratio_vs_baseline'][m] >= 0.9)} |")
    r = results.get("warm_frames", {})
    if r.get("first_process"):
        fmt = lambda run: ", ".join(f"{x:.2f}" for x in run["frames_s"])
        L.append(f"| first frames of a process ({r['scene']}): seconds of frames 1, 2, 3 | first process {fmt(r['first_process'])}; "
                 f"the next process {fmt(r['second_process'])} (kernels from the disk cache) | - | - |")
    r = results.get("against_base", {})
    if r.get("rows"):
        ratios = ", ".join(f"{k} {v['ratio']:.3f}x ({min(v['ratios']):.2f}-{max(v['ratios']):.2f})"
                           for k, v in r["rows"].items())
        L.append(f"| this tree against commit {r.get('base_commit', '?')} (`--only against_base --base TREE`), "
                 f"frame time this / base, median of {r['processes']} processes (their range) | {ratios} | "
                 f"throughput, ess_auto within 3 %; every image the same bits | {yes(r['pass'])} |")
    if "vtk" in results:
        r = results["vtk"]
        if "skipped" in r:
            L.append(f"| VTK fixed-point ray caster | skipped: {r['skipped']} | faster | - |")
        else:
            t = r["timings"]
            L.append(f"| VTK {r['vtk_version']} vtkFixedPointVolumeRayCastMapper, same volume/view/sample distance | "
                     f"VTK {t['vtk_fixed_point']['median_s'] * 1e3:.0f} ms, preint {t['preint']['median_s'] * 1e3:.0f} ms "
                     f"per frame: {r['preint_speedup_over_vtk']:.2f}x | faster | {yes(r['pass'])} |")
    for subject, r in results.get("quality", {}).get("subjects", {}).items():
        for name, c in r.get("candidates", {}).items():
            e = c["at_1_voxel"]
            if "fetch_ratio" in c:
                L.append(f"| equal quality ({subject}, comb TF): post against {name} at 1 voxel "
                         f"(rel. RMSE {e['rel_rmse']:.4f}, {e['fetches_per_ray']:.0f} fetches a ray) | post step "
                         f"{c['post_step']:.2f}: {c['fetch_ratio']:.2f}x the fetches, {c['time_ratio']:.2f}x the time "
                         f"(paired, {r['timed_pixels']}) | >= 4x, >= 2.5x (best mode) | "
                         f"{yes(c['fetch_ratio'] >= 4 and c['time_ratio'] >= 2.5) if name == r.get('best') else '-'} |")
            else:
                L.append(f"| equal quality ({subject}): post against {name} | post never reached its error "
                         f"(rel. RMSE {e['rel_rmse']:.4f}) over the steps tried | >= 4x | - |")
    if "tables" in results:
        r = results["tables"]
        get = lambda k, n: next(x["median_ms"] for x in r["rows"] if x["kind"] == k and x["N"] == n)
        L.append(f"| full 2-D table 256² | {get('full2d', 256):.1f} ms | < 10 ms | {yes(get('full2d', 256) < 10)} |")
        L.append(f"| full 2-D table 1024² | {get('full2d', 1024):.0f} ms | < 200 ms | {yes(get('full2d', 1024) < 200)} |")
        one = max(get("nosa (1-D integral functions)", 4096), get("mean1d (1-D arithmetic mean)", 4096))
        L.append(f"| 1-D tables, N = 4096 | {one:.2f} ms | < 1 ms | {yes(one < 1)} |")
        L.append(f"| full 2-D table 4096² (12 bit) | {get('full2d', 4096):.0f} ms, 256 MiB | fits the budget | - |")
    if "scattering" in results:
        r = results["scattering"]
        t = r["timings"]
        L.append(f"| single scattering, CT head {r['pixels']} (albedo 0.8, a directional light) | shadow grid "
                 f"{t['single, shadow grid']['median_s'] * 1e3:.0f} ms, shadow rays {t['single, shadow rays']['median_s'] * 1e3:.0f} ms, "
                 f"unlit {t['unlit']['median_s'] * 1e3:.0f} ms: {r['grid_over_unlit']:.1f}x ({r['rays_over_unlit']:.0f}x with rays) "
                 f"| <= 8x | {yes(r['grid_over_unlit'] <= 8)} |")
        v = r["volpath"]
        L.append(f"| single scattering against volpath max_depth 2, {v['pixels']} | volpath {v['seconds_for_1pc']:.1f} s to 1 % "
                 f"noise (extrapolated), preint {r['preint_seconds_small'] * 1e3:.0f} ms: {r['speedup_over_volpath_1pc']:.0f}x; "
                 f"chi^2 per pixel {v['chi2_per_pixel_preint']:.2f} | >= 100x | {yes(r['speedup_over_volpath_1pc'] >= 100)} |")
    if "gradients" in results:
        r = results["gradients"]
        for tf in ("comb", "smooth"):
            rows = [x for x in r["rows"] if x["tf"] == tf]
            cell = ", ".join(f"{x['mode']} {x['ratio']:.2f}x" for x in rows)
            worst = max(x["ratio"] for x in rows if x["mode"] != "pre")
            L.append(f"| one reverse-mode gradient (tf_color, tf_extinction) / primal frame, CT head {r['pixels']}, "
                     f"1 voxel, {tf} TF | {cell} | <= 4x | {yes(worst <= 4.0)} (pre: report) |")
            L.append(f"| one forward-mode tangent / primal frame, {tf} TF | "
                     + ", ".join(f"{x['mode']} {x['forward_ratio']:.2f}x" for x in rows) + " | report | - |")
        m = r["memory"]
        L.append("| gradient peak RSS / primal's (own processes; post, preint; steps 1, 1/4) | "
                 + ", ".join(f"{x['mode']} @{x['step']:g}: {x['peak_ratio']:.2f}x ({x['gradient_above_scene_gib'] * 1024:.0f} "
                             f"vs {x['primal_above_scene_gib'] * 1024:.0f} MiB above the scene)" for x in m)
                 + f" | <= 3x | {yes(all(x['peak_ratio'] <= 3 for x in m))} |")
    if "volpath" in results:
        r = results["volpath"]
        L.append(f"| volpath, same transmittance image to 1 % rel. RMSE | "
                 f"{r['volpath_seconds_for_1pc (extrapolated, noise ~ 1/sqrt(spp))']:.1f} s "
                 f"({r['volpath_spp_for_1pc']:.0f} spp) vs preint {r['preint_seconds'] * 1e3:.0f} ms: "
                 f"{r['preint_speedup']:.0f}x | report | - |")
    if "cubic_parts" in results:
        r = results["cubic_parts"]
        parts = ", ".join(f"{k}: {v['rel_rmse']:.1e} in {v['seconds'] * 1e3:.0f} ms" for k, v in r["parts"].items())
        L.append(f"| segments=cubic, parts a piece ({r['scene']}): rel. RMSE and frame | {parts} "
                 f"(default {r['default']}) | report | - |")
    if "volume_properties" in results:
        r = results["volume_properties"]
        L.append(f"| volume properties on the CT head ({r['pixels']}), frame vs the default composite | "
                 + ", ".join(f"{row['case']} {row['vs_composite']:.2f}x" for row in r["rows"] if row["case"] != "composite")
                 + " | measured cost | - |")
    if "ert" in results:
        r = results["ert"]
        L.append(f"| early ray termination, opaque TF | {r['speedup']:.2f}x, max change {r['max_abs_image_change']:.1e} "
                 f"| measured effect | - |")
    if "ess" in results:
        r = results["ess"]
        for label, run in r.get("runs", {}).items():
            holds = yes(run["frame_speedup"] >= 3 and run["max_abs_image_change"] <= 1e-4) \
                if label.startswith("bone") else "-"
            L.append(f"| empty-space skipping, CT head, {label} | frame {run['frame_speedup']:.2f}x, "
                     f"kernel {run['kernel_speedup']:.2f}x, max change {run['max_abs_image_change']:.1e} | "
                     f"{'>= 3x, <= 1e-4' if label.startswith('bone') else 'upper bound'} | {holds} |")
    if "big_volumes" in results:
        r = results["big_volumes"]
        for x in r["rows"]:
            if "error" in x:
                L.append(f"| big volume {x['n']}^3 {x['dtype']} | failed: {x['error']} | - | **no** |")
                continue
            target, holds = "report", "-"
            mode = x.get("classification", "preint")
            if mode == "pre":
                setup = x["first_frame_s"] - x["warm_frame_s"]
                target, holds = f"pre set-up (first - warm: {setup:.2f} s) <= 5 s at 512^3", yes(setup <= 5) if x["n"] == 512 else "-"
            elif (x["n"], x["dtype"]) == (512, "uint16"):
                ok = x["load_s"] <= 3 and x["peak_rss_gib"] <= 2.5 and x["first_frame_s"] <= x["warm_frame_s"] + 2
                target, holds = "load <= 3 s, peak <= 2.5 GiB, first <= warm + 2 s", yes(ok)
            elif (x["n"], x["dtype"]) == (1024, "uint8"):
                target, holds = "peak <= 8 GiB", yes(x["peak_rss_gib"] <= 8)
            L.append(f"| big volume {x['n']}^3 {x['dtype']} ({x['file_gib']:.2f} GiB file), {mode}, 256² frames | load "
                     f"{x['load_s']:.2f} s, first frame {x['first_frame_s']:.2f} s, warm {x['warm_frame_s']:.2f} s, "
                     f"peak RSS {x['peak_rss_gib']:.2f} GiB | {target} | {holds} |")
    if "turntable" in results:
        r = results["turntable"]
        one, two = r["runs"]["one process"], r["runs"]["two Dask workers"]
        L.append(f"| {r['frames']}-frame CT-head turntable, {r['pixels']}, `preint animate` | one process "
                 f"{one['frames_per_second']:.1f} frames/s, two Dask workers {two['frames_per_second']:.1f} frames/s "
                 f"({r['speedup_two_workers']:.2f}x; 2 cores, each worker loads the scene), frames identical: "
                 f"{'yes' if r['frames_identical'] else 'no'} | report | - |")
    if "ess_auto" in results:
        r = results["ess_auto"]
        for label, run in r["runs"].items():
            dense = label.startswith("dense")
            L.append(f"| automatic skipping (the default), {label}, {run['pixels']} | "
                     f"{run['empty_fraction']:.0%} of cells empty, skipping {'on' if run['default_uses_skipping'] else 'off'}: "
                     + (f"{run['default_over_off']:.3f}x the frame with skipping off | <= 1.03x | {yes(run['default_over_off'] <= 1.03)} |"
                        if dense else f"{run['off_over_default']:.2f}x faster than off | >= 3x | {yes(run['off_over_default'] >= 3.0)} |"))
    if "colormaps" in results:
        r = results["colormaps"]
        if "skipped" in r:
            L.append(f"| ParaView colour spaces vs vtkColorTransferFunction | skipped: {r['skipped']} | <= 1e-3 | - |")
        else:
            by = {}
            for x in r["rows"]:
                by[x["space"]] = max(by.get(x["space"], 0.0), x["max_abs_diff"])
            L.append(f"| ParaView colour spaces vs VTK {r['vtk_version']} vtkColorTransferFunction (4 maps, linear and "
                     f"log scale) | max colour difference " + ", ".join(f"{k} {v:.1e}" for k, v in by.items())
                     + f" | <= 1e-3 | {yes(r['pass'])} |")
    if "defaults" in results:
        r = results["defaults"]
        for name, x in r.get("subjects", {}).items():
            post = (f"post reaches it at step {x['post_step']:.3g}" if x["post_reaches"] else
                    f"post never does: at 1/64 voxel {x['post_error_at_step']:.1e} (a bound)")
            L.append(f"| defaults ({{\"type\": \"preint\"}}) against post, {name}, comb TF, ERT off | default "
                     f"{x['default']['rel_rmse']:.1e} (old default {x['old_default']['rel_rmse']:.1e}); {post}: "
                     f"{x['sample_ratio']:.1f}x the fetches, {x['time_ratio']:.2f}x the time (paired, {r.get('pixels', '512x512')}); "
                     f"a default frame {x['default_over_old_time']:.1f}x the old default's | >= 8x, >= 3x | {yes(x['pass'])} |")
        for name, x in r.get("peaks", {}).items():
            ok = x["default_1"] <= 1e-3 and x["default_quarter"] <= 3e-4
            L.append(f"| narrow peaks (5, width 0.004-0.005, off-grid), {name}: defaults at 1 and 1/4 voxel | "
                     f"{x['default_1']:.1e}, {x['default_quarter']:.1e} (old default at 1: {x['old_default_1']:.1e}; post at 1/4: "
                     f"{x['post_quarter']:.1e}) | <= 1e-3, <= 3e-4 | {yes(ok)} |")
        dn = r.get("dense")
        if dn:
            L.append(f"| a default frame on a dense volume ({dn['scene']}) against the old default | unlit "
                     f"{dn['unlit']['default_s'] * 1e3:.0f} ms vs {dn['unlit']['old_default_s'] * 1e3:.0f} ms "
                     f"({dn['unlit']['ratio']:.1f}x), lit {dn['lit']['default_s'] * 1e3:.0f} ms vs "
                     f"{dn['lit']['old_default_s'] * 1e3:.0f} ms ({dn['lit']['ratio']:.1f}x) | report | - |")
    if "tf_edit" in results:
        r = results["tf_edit"]
        exact_rows = [x for x in r["rows"] if x["table_size"] == "exact"]
        if exact_rows:
            L.append(f"| TF edit (peaks moved, colour changed) + params.update() + frame over a frame, exact TF (the "
                     f"default), CT head {r['pixels']} | " + ", ".join(f"{x['mode']} {x['edit']} {x['ratio']:.2f}x" for x in exact_rows)
                     + f"; largest table built per edit {max(x['largest_table_built_bytes'] for x in exact_rows)} bytes | "
                     f"<= 1.05x, no table > 1 MiB | {yes(max(x['ratio'] for x in exact_rows) <= 1.05)} |")
        for n, limit in ((256, 1.3), (1024, 2.0)):
            for kind, what in (("peaks", "peaks moved"), ("colour", "colour changed")):
                rs = [x for x in r["rows"] if x["table_size"] == n and x.get("edit", "peaks") == kind]
                worst = max(rs, key=lambda x: x["ratio"])
                L.append(f"| TF edit ({what}) + params.update() + frame over a frame, CT head {r['pixels']}, "
                         f"table {n} | " + ", ".join(f"{x['mode']} {x['ratio']:.2f}x" for x in rs)
                         + f" (frames {min(x['frame_s'] for x in rs) * 1e3:.0f}-{max(x['frame_s'] for x in rs) * 1e3:.0f} ms) "
                         f"| <= {limit}x | {yes(worst['ratio'] <= limit)} |")
        L.append(f"| full 2-D table 4096² rebuilt after a TF change | {r['full2d_4096_rebuild_s']:.2f} s | <= 0.6 s | "
                 f"{yes(r['full2d_4096_rebuild_s'] <= 0.6)} |")
        nv = r["new_volume"]
        t = nv["timings"]
        L.append(f"| new volume (same shape) through params + frame | {t['new_volume']['median_s'] * 1e3:.0f} ms vs "
                 f"2 frames + grid build (min/max, empty cubes) {(2 * t['frame']['median_s'] + t['grid_build']['median_s']) * 1e3:.0f} ms: "
                 f"{nv['ratio_to_2_frames_plus_grid']:.2f} | <= 1 | {yes(nv['ratio_to_2_frames_plus_grid'] <= 1.0)} |")
    L += ["", "Plots: " + ", ".join(f"[{p}]({p})" for p in meta["plots"]) if meta["plots"] else "", "",
          "Per-case JSON files beside this page hold every timing (all repetitions, first-call "
          "compile time, kernel time)."]
    with open(os.path.join(OUT, "README.md"), "w") as f:
        f.write("\n".join(L) + "\n")
    if not readme:
        return
    import readme_block
    table = [line for line in L if line.startswith("|")]
    readme_block.update("bench", "\n".join(
        [f"Measured by `python scripts/bench.py` ({meta['date']}, {meta['cores']} cores; details and "
         "plots in [results/bench/](results/bench/README.md)):", ""] + table))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="smaller volumes and images: a smoke run, written to a temporary folder "
                         "so results/ and the README keep the real numbers")
    ap.add_argument("--only", nargs="+", choices=list(CASES))
    ap.add_argument("--write", action="store_true",
                    help="write results/bench/ and the README's performance block (else a temporary folder)")
    ap.add_argument("--report", action="store_true",
                    help="only rebuild results/bench/README.md and the README's block from results/bench/*.json")
    ap.add_argument("--base", metavar="TREE", help="case against_base: the checkout to compare with")
    ap.add_argument("--against-once", metavar="TREE", help=argparse.SUPPRESS)   # one process of against_base
    args = ap.parse_args(argv)
    if args.report:
        args.only = []
    if args.quick and args.write:
        ap.error("--write: a --quick run's numbers are not the results (written to a temporary folder)")
    write = (args.write or args.report) and not args.quick
    global OUT
    kept = OUT                       # the last written results, kept in the summary of --only
    if not write:
        OUT = tempfile.mkdtemp(prefix="preint-bench-quick-" if args.quick else "preint-bench-")
    os.makedirs(OUT, exist_ok=True)
    gen = os.path.join(ROOT, "scenes", "generated")
    os.makedirs(gen, exist_ok=True)
    sizes = (32, 64) if args.quick else (64, 128, 256)
    ml_paths = {}
    for n in sizes:
        p = os.path.join(gen, f"ml{n}.npy")
        if not os.path.isfile(p):
            np.save(p, synthetic.marschner_lobb(n))
        ml_paths[n] = p
    tmp = tempfile.mkdtemp(prefix="preint-bench-")
    ctx = {"ml_paths": ml_paths, "ml_n": sizes[-1], "ml_path": ml_paths[sizes[-1]],
           "res": 128 if args.quick else 512, "quality_res": 48 if args.quick else 128,
           "reps": 3 if args.quick else 5, "tmp": tmp,
           "tf_smooth": write_tf(os.path.join(tmp, "smooth.json"), **SMOOTH), "base": args.base}
    if args.quick:
        ctx["ml_paths"][128] = ml_paths[sizes[-1]]
    if args.against_once:
        print(json.dumps(against_base_once(ctx, args.against_once)))
        return 0
    results = {}
    for name in (args.only if args.only is not None else CASES):
        log(f"[bench] {name} ...")
        t = time.perf_counter()
        results[name] = CASES[name](ctx)
        results[name]["case_seconds"] = time.perf_counter() - t
        with open(os.path.join(OUT, f"{name}.json"), "w") as f:
            json.dump(results[name], f, indent=1)
        log(f"[bench] {name}: {json.dumps({k: v for k, v in results[name].items() if k in ('pass', 'speedup', 'throughput_ratio_vs_baseline', 'preint_speedup_over_vtk', 'fetch_ratio', 'time_ratio', 'checks', 'preint_speedup')})}")
    if args.only is not None:  # keep the other cases' last results in the summary
        for name in CASES:
            p = os.path.join(kept, f"{name}.json")
            if name not in results and os.path.isfile(p):
                with open(p) as f:
                    results[name] = json.load(f)
    meta = {"machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "date": time.strftime("%Y-%m-%d"), "plots": plots(results)}
    summary(results, meta, readme=write)
    log(f"[bench] wrote {OUT}/README.md" + ("" if write else " (pass --write to update results/bench and README.md)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
