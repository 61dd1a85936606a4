"""Speed: throughput against the minimal marcher, VTK's ray caster, scaling, warm frames, and
this tree against another commit."""
import json
import os
import statistics
import sys

import mitsuba as mi
import numpy as np

from preint import references, tables
from preint.tf import TransferFunction

from .common import (ROOT, SHARED, Case, baseline_frame, head_scene, interleaved, log, make_scene, medium_of,
                     preint_int, render, save_plot, write_tf, yes)


def _t(sc, ctx):
    s = interleaved({"r": lambda: mi.render(sc)}, max(2, ctx["reps"] // 2))["r"]
    return {"median_s": s["median_s"], "first_call_compile_s": s["first_call_compile_s"]}


def case_throughput(ctx):
    """Production integrator vs the minimal marcher: same volume, rays, step (post, preint)."""
    n_vox, res = ctx["ml_n"], ctx["res"]
    vol, tf = ctx["ml_path"], ctx["tf_smooth"]
    scenes = {m: make_scene(vol, tf, preint_int(m, 1.0, ert_threshold=0.0, empty_space_skipping=False), res)
              for m in ("post", "preint")}
    med = medium_of(scenes["post"])
    d = med.voxel_size
    table = mi.Texture2f(mi.TensorXf(tables.get_table("full2d", med.tf, 256, d)))
    o, w, _ = references.camera_rays(scenes["post"])
    t0, t1 = references.box_interval(o, w)
    samples = float(np.sum(np.ceil((t1 - t0)[t1 > t0] / d - 1e-4)))
    base = lambda tab: baseline_frame("throughput", scenes["post"], med, tab)

    cases = {"baseline_post": base(None), "preint_post": lambda: mi.render(scenes["post"]),
             "baseline_preint": base(table), "preint_preint": lambda: mi.render(scenes["preint"])}
    st = interleaved(cases, ctx["reps"])
    for s in st.values():
        s["Msamples_per_s"] = samples / s["median_s"] / 1e6
    ratios = {m: st["baseline_" + m]["median_s"] / st["preint_" + m]["median_s"] for m in ("post", "preint")}
    return {"volume": f"Marschner-Lobb {n_vox}^3", "pixels": f"{res}x{res}", "step_voxels": 1,
            "samples_per_frame": samples, "timings": st, "throughput_ratio_vs_baseline": ratios,
            "target": ">= 0.9 x the baseline", "pass": all(r >= 0.9 for r in ratios.values())}


def _vtk_pipeline(vtk, numpy_support, data, tf_path, res, background=None):
    """(window, mapper) of VTK's fixed-point caster on one volume (float32 in [0, 1], the unit
    cube), looking down z orthographically at one voxel a sample (the shortest edge); its
    points where our voxel centres are (one voxel = 1), so its box is the unit cube less half a
    voxel a side."""
    nz, ny, nx = data.shape
    tf = TransferFunction.from_json(tf_path)
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    n = max(nx, ny, nz)
    img.SetSpacing(n / nx, n / ny, n / nz)            # the unit cube, scaled: one voxel = 1
    # voxel centre i at (i + 1/2) / nx of the unit cube, i.e. (i + 1/2) n / nx - 1/2 in VTK's frame
    img.SetOrigin(*(0.5 * n / m - 0.5 for m in (nx, ny, nz)))
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(data.ravel(), deep=True, array_type=vtk.VTK_FLOAT))
    voxel = 1.0 / n
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    for s_, c, k in zip(tf.points, tf.color, tf.extinction):
        ctf.AddRGBPoint(float(s_), *map(float, c))
        otf.AddPoint(float(s_), float(1 - np.exp(-k * voxel)))   # opacity per voxel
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
    if background is not None:
        ren.SetBackground(*background)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetSize(res, res)
    win.AddRenderer(ren)
    cam = ren.GetActiveCamera()
    c = ((n - 1) / 2,) * 3
    cam.ParallelProjectionOn()
    cam.SetFocalPoint(*c)
    cam.SetPosition(c[0], c[1], c[2] + 3 * n)
    cam.SetViewUp(0, 1, 0)
    cam.SetParallelScale(n / 2)
    ren.ResetCameraClippingRange()
    return win, mapper


def _vtk_timings(vtk, numpy_support, data, path, tf_path, res, reps, sample_distance=1.0):
    """Frame times of VTK's fixed-point caster at ``sample_distance`` voxels (key
    "vtk_fixed_point") and of the defaults ("preint") on one volume and view, interleaved."""
    win, mapper = _vtk_pipeline(vtk, numpy_support, data, tf_path, res)
    mapper.SetSampleDistance(sample_distance)
    cam = win.GetRenderers().GetFirstRenderer().GetActiveCamera()
    sc = make_scene(path, tf_path, {"type": "preint"}, res)

    def vtk_frame():
        cam.Azimuth(1e-3)      # a new view each frame: nothing cached
        win.Render()
    return interleaved({"vtk_fixed_point": vtk_frame, "preint": lambda: mi.render(sc)}, reps)


def _vtk_frames(vtk, numpy_support, data, path, tf_path, res, reps):
    """VTK's fixed-point caster and the defaults on one volume, the same view and sample
    distance (``_vtk_pipeline``)."""
    st = _vtk_timings(vtk, numpy_support, data, path, tf_path, res, reps)
    return {"shape": list(data.shape), "timings": st,
            "preint_speedup_over_vtk": st["vtk_fixed_point"]["median_s"] / st["preint"]["median_s"]}


#: VTK's sample distances (voxels) measured for its error
VTK_SAMPLE_DISTANCES = (1.0, 0.5, 0.25, 0.125)


def _vtk_error(vtk, numpy_support, data, path, tf_path, res=64):
    """VTK's image error and the defaults' against one fine-step reference (relative RMS, the
    defaults case's metric), on VTK's own box: our scene cropped to the unit cube less half
    a voxel a side (where VTK has no points), the same orthographic view and background, the
    pixels inside the box; VTK at each of VTK_SAMPLE_DISTANCES (its frame buffer is 8-bit)."""
    from preint import metrics
    nz, ny, nx = data.shape
    lo, hi = [0.5 / m for m in (nx, ny, nz)], [1.0 - 0.5 / m for m in (nx, ny, nz)]
    crop = {"crop": " ".join(f"{v}" for v in lo + hi)}
    ref = references.fine_step_image(make_scene(path, tf_path, preint_int("post"), res, medium=crop),
                                     tol=2e-4, h_max=1 / 128)
    ours = render(make_scene(path, tf_path, {"type": "preint"}, res, medium=crop))
    c = (np.arange(res) + 0.5) / res
    # rows run down y, columns along x; a pixel's margin keeps the box's edge out
    inside = (c[::-1, None] > lo[1] + 1.0 / res) & (c[::-1, None] < hi[1] - 1.0 / res) \
        & (c[None, :] > lo[0] + 1.0 / res) & (c[None, :] < hi[0] - 1.0 / res)
    err = lambda img: metrics.rel_rmse(img[inside], ref.image[inside])
    win, mapper = _vtk_pipeline(vtk, numpy_support, data, tf_path, res, background=(0.3, 0.3, 0.3))
    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    vtk_err = {}
    for d in VTK_SAMPLE_DISTANCES:
        mapper.SetSampleDistance(d)
        win.Render()
        grab.Modified()
        grab.Update()
        rgb = numpy_support.vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars()).reshape(res, res, 3)
        vtk_err[str(d)] = err(rgb[::-1].astype(np.float64) / 255.0)      # VTK's rows run bottom-up
    return {"pixels": f"{res}x{res}", "reference": f"voxel/{1 / ref.h_voxels:.0f}, last halving {ref.change:.1e}",
            "default_rel_rmse": err(ours), "vtk_rel_rmse": vtk_err}


def case_vtk(ctx):
    """VTK's vtkFixedPointVolumeRayCastMapper against the defaults ({"type": "preint"}) on the
    same volume, view and sample distance: Marschner-Lobb and the CT head (float32); and at
    equal error: both against one fine-step reference on VTK's box, VTK down to 1/8 voxel."""
    try:
        import vtk
        from vtk.util import numpy_support
    except ImportError:
        return {"skipped": "pip vtk is not installed (pip install -e .[bench])"}
    from .default_cost import head_float32
    volumes = [(f"Marschner-Lobb {ctx['ml_n']}^3", ctx["ml_path"])]
    head = head_float32(ctx)
    if head is not None:
        volumes.append(("CT head", head))
    rows = {}
    for name, path in volumes:
        data = np.load(path)
        rows[name] = _vtk_frames(vtk, numpy_support, data, path, ctx["tf_smooth"], ctx["res"], ctx["reps"])
        log(f"  vtk, {name}: preint {rows[name]['preint_speedup_over_vtk']:.2f}x faster")
        e = _vtk_error(vtk, numpy_support, data, path, ctx["tf_smooth"])
        finest = _vtk_timings(vtk, numpy_support, data, path, ctx["tf_smooth"], ctx["res"], max(2, ctx["reps"] // 2),
                              VTK_SAMPLE_DISTANCES[-1])
        e["finest_timings"] = {"vtk_finest": finest["vtk_fixed_point"], "preint": finest["preint"]}
        e["vtk_reaches_default"] = min(e["vtk_rel_rmse"].values()) <= e["default_rel_rmse"]
        rows[name]["equal_error"] = e
        log(f"  vtk, {name}: error default {e['default_rel_rmse']:.1e}, VTK {e['vtk_rel_rmse']}")
    return {"pixels": f"{ctx['res']}x{ctx['res']}", "sample_distance_voxels": 1, "integrator": {"type": "preint"},
            "vtk_version": vtk.vtkVersion.GetVTKVersion(), "rows": rows,
            "target": "faster per frame than VTK", "pass": all(r["preint_speedup_over_vtk"] > 1.0 for r in rows.values())}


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
        # one process of bench.py (this module is not a script: run as one, it sets no variant)
        cmd = [sys.executable, os.path.join(ROOT, "scripts", "bench.py"), "--against-once", ctx["base"]] + \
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


def rows_throughput(r):
    """The summary table's rows of case throughput."""
    L = []
    t = r["timings"]
    for m in ("post", "preint"):
        L.append(f"| throughput, {m} ({r['volume']}, {r['pixels']}, 1 sample/voxel) | "
                 f"{t['preint_' + m]['Msamples_per_s']:.0f} M samples/s vs baseline "
                 f"{t['baseline_' + m]['Msamples_per_s']:.0f}: {r['throughput_ratio_vs_baseline'][m]:.2f}x | "
                 f">= 0.9x | {yes(r['throughput_ratio_vs_baseline'][m] >= 0.9)} |")
    return L


def rows_vtk(r):
    """The summary table's rows of case vtk."""
    L = []
    if "skipped" in r:
        L.append(f"| VTK fixed-point ray caster | skipped: {r['skipped']} | faster | - |")
    for name, row in r.get("rows", {}).items():
        t = row["timings"]
        L.append(f"| VTK {r['vtk_version']} vtkFixedPointVolumeRayCastMapper against the defaults, {name}, "
                 f"{r['pixels']}, same view and sample distance | VTK {t['vtk_fixed_point']['median_s'] * 1e3:.0f} ms, "
                 f"preint {t['preint']['median_s'] * 1e3:.0f} ms per frame: {row['preint_speedup_over_vtk']:.2f}x | "
                 f"faster | {yes(row['preint_speedup_over_vtk'] > 1.0)} |")
        e = row.get("equal_error")
        if e is not None:
            errs = ", ".join(f"{float(d):g}: {v:.1e}" for d, v in e["vtk_rel_rmse"].items())
            ft = e["finest_timings"]
            L.append(f"| VTK against the defaults at equal error, {name}: both against one fine-step reference "
                     f"({e['reference']}) on VTK's box, {e['pixels']} | default {e['default_rel_rmse']:.1e}; VTK at "
                     f"sample distance (voxels) {errs} (8-bit frame buffer); VTK at "
                     f"{VTK_SAMPLE_DISTANCES[-1]:g} voxel {ft['vtk_finest']['median_s'] * 1e3:.0f} ms, the default "
                     f"{ft['preint']['median_s'] * 1e3:.0f} ms ({r['pixels']}) | VTK reaches the default's error | "
                     f"{'yes' if e['vtk_reaches_default'] else 'never'} |")
    return L


def plot_scaling(r, plt, out):
    """Case scaling's plot into ``out``: the file names written."""
    rows = r["rows"]
    axes = ["pixels", "steps per ray", "volume edge (voxels)"]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for a, name in zip(ax, axes):
        for mode in ("post", "preint"):
            sel = [r for r in rows if r["axis"] == name and r["mode"] == mode]
            a.loglog([r["x"] for r in sel], [r["median_s"] for r in sel], "o-", label=mode)
        a.set_xlabel(name), a.set_ylabel("frame time [s]"), a.legend()
    return save_plot(fig, out, "scaling.png")


def rows_warm_frames(r):
    """The summary table's rows of case warm_frames."""
    L = []
    if r.get("first_process"):
        fmt = lambda run: ", ".join(f"{x:.2f}" for x in run["frames_s"])
        L.append(f"| first frames of a process ({r['scene']}): seconds of frames 1, 2, 3 | first process {fmt(r['first_process'])}; "
                 f"the next process {fmt(r['second_process'])} (kernels from the disk cache) | - | - |")
    return L


def rows_against_base(r):
    """The summary table's rows of case against_base."""
    L = []
    if r.get("rows"):
        ratios = ", ".join(f"{k} {v['ratio']:.3f}x ({min(v['ratios']):.2f}-{max(v['ratios']):.2f})"
                           for k, v in r["rows"].items())
        L.append(f"| this tree against commit {r.get('base_commit', '?')} (`--only against_base --base TREE`), "
                 f"frame time this / base, median of {r['processes']} processes (their range) | {ratios} | "
                 f"throughput, ess_auto within 3 %; every image the same bits | {yes(r['pass'])} |")
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "throughput": Case(case_throughput, rows_throughput, None),
    "vtk": Case(case_vtk, rows_vtk, None),
    "scaling": Case(case_scaling, None, plot_scaling),
    "warm_frames": Case(case_warm_frames, rows_warm_frames, None),
    "against_base": Case(case_against_base, rows_against_base, None),
}
