"""Quality: error against fine-step references, equal-quality comparisons with post, the
defaults, cubic parts, volpath and the colour spaces against VTK."""
import os
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from preint import metrics, references

from .common import (HEAD_CAM, ROOT, SHARED, T4, Case, head_scene, interleaved, log, make_scene, preint_int,
    render, save_plot, write_tf, yes)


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
    f = sc.integrator().render_measured(sc, count_fetches=True)[1].fetches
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


def rows_quality(res):
    """The summary table's rows of case quality."""
    L = []
    for subject, r in res.get("subjects", {}).items():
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
    return L


def plot_quality(r, plt, out):
    """Case quality's plot into ``out``: the file names written."""
    subjects = r.get("subjects", {})
    if not (subjects):
        return []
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
    return save_plot(fig, out, "quality.png")


def rows_cubic_parts(r):
    """The summary table's rows of case cubic_parts."""
    L = []
    parts = ", ".join(f"{k}: {v['rel_rmse']:.1e} in {v['seconds'] * 1e3:.0f} ms" for k, v in r["parts"].items())
    L.append(f"| segments=cubic, parts a piece ({r['scene']}): rel. RMSE and frame | {parts} "
             f"(default {r['default']}) | report | - |")
    return L


def rows_volpath(r):
    """The summary table's rows of case volpath."""
    L = []
    L.append(f"| volpath, same transmittance image to 1 % rel. RMSE | "
             f"{r['volpath_seconds_for_1pc (extrapolated, noise ~ 1/sqrt(spp))']:.1f} s "
             f"({r['volpath_spp_for_1pc']:.0f} spp) vs preint {r['preint_seconds'] * 1e3:.0f} ms: "
             f"{r['preint_speedup']:.0f}x | report | - |")
    return L


def rows_defaults(r):
    """The summary table's rows of case defaults."""
    L = []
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
    return L


def rows_colormaps(r):
    """The summary table's rows of case colormaps."""
    L = []
    if "skipped" in r:
        L.append(f"| ParaView colour spaces vs vtkColorTransferFunction | skipped: {r['skipped']} | <= 1e-3 | - |")
    else:
        by = {}
        for x in r["rows"]:
            by[x["space"]] = max(by.get(x["space"], 0.0), x["max_abs_diff"])
        L.append(f"| ParaView colour spaces vs VTK {r['vtk_version']} vtkColorTransferFunction (4 maps, linear and "
                 f"log scale) | max colour difference " + ", ".join(f"{k} {v:.1e}" for k, v in by.items())
                 + f" | <= 1e-3 | {yes(r['pass'])} |")
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "quality": Case(case_quality, rows_quality, plot_quality),
    "cubic_parts": Case(case_cubic_parts, rows_cubic_parts, None),
    "volpath": Case(case_volpath, rows_volpath, None),
    "defaults": Case(case_defaults, rows_defaults, None),
    "colormaps": Case(case_colormaps, rows_colormaps, None),
}
