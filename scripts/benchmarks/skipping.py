"""Early ray termination and empty-space skipping: what each buys, and the automatic choice."""
import os

import mitsuba as mi
import numpy as np

from .common import Case, head_scene, interleaved, make_scene, preint_int, render, write_tf, yes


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
            out["macro_cell_voxels_xyz"] = list(on.integrator().render_measured(on)[1].macro_cell)   # (auto)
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
        stats = scs["default"].integrator().render_measured(scs["default"])[1]
        runs[label] = {"pixels": f"{res}x{res}", "timings": st,
                       "default_uses_skipping": stats.skipping, "empty_fraction": stats.empty_fraction,
                       "default_over_off": st["default"]["median_s"] / st["off"]["median_s"],
                       "off_over_default": st["off"]["median_s"] / st["default"]["median_s"]}
    dense, head = runs["dense (128^3 blocks, smooth TF)"], runs["bone-only CT head"]
    checks = {"dense: default <= 1.03x skipping off": dense["default_over_off"] <= 1.03,
              "bone-only head: default >= 3x skipping off": head["off_over_default"] >= 3.0}
    return {"runs": runs, "checks": checks, "pass": all(checks.values())}


def rows_ert(r):
    """The summary table's rows of case ert."""
    L = []
    L.append(f"| early ray termination, opaque TF | {r['speedup']:.2f}x, max change {r['max_abs_image_change']:.1e} "
             f"| measured effect | - |")
    return L


def rows_ess(r):
    """The summary table's rows of case ess."""
    L = []
    for label, run in r.get("runs", {}).items():
        holds = yes(run["frame_speedup"] >= 3 and run["max_abs_image_change"] <= 1e-4) \
            if label.startswith("bone") else "-"
        L.append(f"| empty-space skipping, CT head, {label} | frame {run['frame_speedup']:.2f}x, "
                 f"kernel {run['kernel_speedup']:.2f}x, max change {run['max_abs_image_change']:.1e} | "
                 f"{'>= 3x, <= 1e-4' if label.startswith('bone') else 'upper bound'} | {holds} |")
    return L


def rows_ess_auto(r):
    """The summary table's rows of case ess_auto."""
    L = []
    for label, run in r["runs"].items():
        dense = label.startswith("dense")
        L.append(f"| automatic skipping (the default), {label}, {run['pixels']} | "
                 f"{run['empty_fraction']:.0%} of cells empty, skipping {'on' if run['default_uses_skipping'] else 'off'}: "
                 + (f"{run['default_over_off']:.3f}x the frame with skipping off | <= 1.03x | {yes(run['default_over_off'] <= 1.03)} |"
                    if dense else f"{run['off_over_default']:.2f}x faster than off | >= 3x | {yes(run['off_over_default'] >= 3.0)} |"))
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "ert": Case(case_ert, rows_ert, None),
    "ess": Case(case_ess, rows_ess, None),
    "ess_auto": Case(case_ess_auto, rows_ess_auto, None),
}
