"""Features' costs: single scattering, gradients, the volume properties."""
import json
import os
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from preint import references

from .common import (HEAD_BOX, HEAD_CAM, KEY, MODES, ROOT, SHARED, UNIT_CUBE, Case, head_scene, interleaved,
    log, preint_int, render, write_tf, yes)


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


def rows_scattering(r):
    """The summary table's rows of case scattering."""
    L = []
    t = r["timings"]
    L.append(f"| single scattering, CT head {r['pixels']} (albedo 0.8, a directional light) | shadow grid "
             f"{t['single, shadow grid']['median_s'] * 1e3:.0f} ms, shadow rays {t['single, shadow rays']['median_s'] * 1e3:.0f} ms, "
             f"unlit {t['unlit']['median_s'] * 1e3:.0f} ms: {r['grid_over_unlit']:.1f}x ({r['rays_over_unlit']:.0f}x with rays) "
             f"| <= 8x | {yes(r['grid_over_unlit'] <= 8)} |")
    v = r["volpath"]
    L.append(f"| single scattering against volpath max_depth 2, {v['pixels']} | volpath {v['seconds_for_1pc']:.1f} s to 1 % "
             f"noise (extrapolated), preint {r['preint_seconds_small'] * 1e3:.0f} ms: {r['speedup_over_volpath_1pc']:.0f}x; "
             f"chi^2 per pixel {v['chi2_per_pixel_preint']:.2f} | >= 100x | {yes(r['speedup_over_volpath_1pc'] >= 100)} |")
    return L


def rows_gradients(r):
    """The summary table's rows of case gradients."""
    L = []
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
    return L


def rows_volume_properties(r):
    """The summary table's rows of case volume_properties."""
    L = []
    L.append(f"| volume properties on the CT head ({r['pixels']}), frame vs the default composite | "
             + ", ".join(f"{row['case']} {row['vs_composite']:.2f}x" for row in r["rows"] if row["case"] != "composite")
             + " | measured cost | - |")
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "scattering": Case(case_scattering, rows_scattering, None),
    "gradients": Case(case_gradients, rows_gradients, None),
    "volume_properties": Case(case_volume_properties, rows_volume_properties, None),
}
