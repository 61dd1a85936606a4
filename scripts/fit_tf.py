"""Reconstruct a transfer function from images: gradients through the preint integrator.

    python scripts/fit_tf.py [--iters 300] [--res 128] [--compare-iters 200] [--out results/fit_tf]

Part 1: eight views of the CT head (../shared/data/headsq.nrrd) rendered with a hidden TF
(scenes/tf/ct_skin_bone.json resampled at 16 evenly spaced control points) by ``preint`` at
one voxel; from a flat start (grey, constant extinction) Adam fits tf_color and tf_extinction
(through a log latent: mi.render with the parameters, dr.backward, params.update(opt)); the
PSNR of a held-out ninth view is tracked.  Part 2, the question pre-integration poses for
optimisation: the same fit at two-voxel steps with ``preint`` and with ``post`` against a
fine-step target (post at 1/16 voxel); which TF is better -- judged by rendering each fitted
TF with the fine-step renderer on the held-out view -- and in how long.

Writes results/fit_tf/: fit.json, curves.png (loss and held-out PSNR), before_after.png
(target, start, fitted), tf.png (hidden and fitted TFs), compare.png (part 2).
"""
import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAD = os.path.join(os.path.dirname(ROOT), "shared", "data", "headsq.nrrd")
HEAD_BOX = (1.0, 1.0, 93 * 1.5 / (64 * 3.2))
TARGET = (0.5, 0.5, 0.34)
POINTS = np.linspace(0.0, 1.0, 16)        # the skin/bone TF's control points
PEAKS = np.linspace(0.0, 1.0, 33)         # the high-frequency TF's: peaks one point wide
KEY = "cube.interior_medium."


def cameras(res):
    import mitsuba as mi
    T = mi.ScalarTransform4f
    views = [(az, 15.0) for az in range(0, 360, 45)] + [(22.5, 40.0)]          # the last: held out
    out = {}
    for k, (az, el) in enumerate(views):
        a, e = np.radians(az), np.radians(el)
        d = 2.4 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        out[f"view{k}"] = {"type": "perspective", "fov": 32,
                           "to_world": T().look_at(origin=list(np.add(TARGET, d)), target=list(TARGET), up=[0, 0, 1]),
                           "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                           "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                                    "pixel_format": "rgb"}}
    return out


def scene(tf, mode, step, res, points=POINTS):
    import mitsuba as mi
    T = mi.ScalarTransform4f
    cube = T().scale(list(HEAD_BOX)) @ T().translate([0.5, 0.5, 0.5]) @ T().scale(0.5)
    # the N-entry tables and even segments, as when results/fit_tf was made (the exact TF's
    # derivative pass unrolls a walk step per control point: slower for a fit's many gradients)
    d = {"type": "scene", "integrator": {"type": "preint", "classification": mode, "step_size": float(step),
                                         "tf_eval": "table", "segments": "even"},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3, 0.3, 0.3]}},
         "cube": {"type": "cube", "to_world": cube, "bsdf": {"type": "null"},
                  "interior": {"type": "tfmedium", "filename": HEAD, "bits": 12,
                               "tf_points": mi.TensorXf(points.astype(np.float32)),
                               "tf_color": mi.TensorXf(tf["color"].astype(np.float32)),
                               "tf_extinction": mi.TensorXf(tf["extinction"].astype(np.float32))}}}
    d.update(cameras(res))
    return mi.load_dict(d)


def hidden_tf():
    from preint.tf import TransferFunction
    tf = TransferFunction.from_json(os.path.join(ROOT, "scenes", "tf", "ct_skin_bone.json"))
    kappa, color = tf(POINTS)
    return {"color": color, "extinction": kappa}


def peaks_tf():
    """Narrow extinction peaks (one control point wide, 1/32 in s) of alternating colour over
    the head's tissue and bone values: the kind of TF pre-integration is for."""
    k = np.arange(len(PEAKS))
    on = (k % 2 == 1) & (PEAKS > 0.2) & (PEAKS < 0.75)
    colors = np.array([[1.0, 0.3, 0.1], [0.2, 0.6, 1.0], [1.0, 0.9, 0.3], [0.3, 1.0, 0.4]])
    return {"color": np.where(on[:, None], colors[(k // 2) % 4], 0.5), "extinction": np.where(on, 40.0, 0.0)}


def flat_tf(points=POINTS):
    return {"color": np.full((len(points), 3), 0.5), "extinction": np.full(len(points), 5.0)}


def psnr(img, ref):
    mse = float(np.mean((np.asarray(img, np.float64) - np.asarray(ref, np.float64)) ** 2))
    return 10.0 * np.log10(1.0 / max(mse, 1e-20))


def render_views(sc, views, spp=1):
    import mitsuba as mi
    return [np.array(mi.render(sc, sensor=k, spp=spp, seed=0)) for k in views]


LR = (0.1, 0.01)      # Adam's learning rate, decayed geometrically over the run


def fit(sc, targets, iters, desc, held_out=None, every=10):
    """Adam on (log extinction, colour) against the training views' targets; returns the
    history and the fitted TF.  ``held_out``: (scene that judges a TF, its sensor, target)."""
    import drjit as dr
    import mitsuba as mi
    from tqdm import tqdm
    params = mi.traverse(sc)
    ext0 = np.array(params[KEY + "tf_extinction"], dtype=np.float64)
    opt = mi.ad.Adam(lr=LR[0])
    opt["log_ext"] = mi.Float(np.log(np.maximum(ext0, 1e-4)).astype(np.float32))
    opt["color"] = mi.Float(np.array(params[KEY + "tf_color"], dtype=np.float32).ravel())

    def apply():
        params[KEY + "tf_extinction"] = mi.TensorXf(dr.exp(opt["log_ext"]))
        params[KEY + "tf_color"] = mi.TensorXf(opt["color"], shape=(dr.width(opt["color"]) // 3, 3))
        params.update()
    apply()
    tgt = [mi.TensorXf(t) for t in targets]
    history, t0 = [], time.perf_counter()
    bar = tqdm(range(iters + 1), desc=desc, unit="it", file=sys.stderr, disable=None)
    for it in bar:
        record = it % every == 0 or it == iters
        if record and held_out is not None:
            with dr.suspend_grad():
                judge, sensor, ref = held_out
                jp = mi.traverse(judge)
                jp[KEY + "tf_extinction"] = mi.TensorXf(np.array(params[KEY + "tf_extinction"]))
                jp[KEY + "tf_color"] = mi.TensorXf(np.array(params[KEY + "tf_color"]))
                jp.update()
                held = psnr(mi.render(judge, sensor=sensor, spp=1, seed=0), ref)
        if it == iters:
            history.append({"iteration": it, "seconds": time.perf_counter() - t0, "loss": history[-1]["loss"]
                            if history else None, "held_out_psnr": held if held_out is not None else None})
            break
        total = 0.0
        for k, t in enumerate(tgt):
            img = mi.render(sc, params, sensor=k, spp=1, seed=it)
            loss = dr.mean(dr.square(img - t), axis=None)
            dr.backward(loss)
            total += float(np.array(loss).ravel()[0])
        opt.set_learning_rate(LR[0] * (LR[1] / LR[0]) ** (it / max(iters - 1, 1)))
        opt.step()
        opt["color"] = dr.clip(opt["color"], 0.0, 1.0)       # projected: a clipped latent keeps its gradient
        apply()
        if record:
            history.append({"iteration": it, "seconds": time.perf_counter() - t0, "loss": total / len(tgt),
                            "held_out_psnr": held if held_out is not None else None})
            bar.set_postfix(loss=f"{total / len(tgt):.2e}", psnr=f"{history[-1]['held_out_psnr'] or 0:.1f}")
    fitted = {"color": np.array(params[KEY + "tf_color"], dtype=np.float64).reshape(-1, 3),
              "extinction": np.array(params[KEY + "tf_extinction"], dtype=np.float64).ravel()}
    return history, fitted


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--compare-iters", type=int, default=200)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "fit_tf"))
    args = ap.parse_args(argv)
    for name in ("iters", "compare_iters", "res"):
        v = getattr(args, name)
        if not 1 <= v <= (4096 if name == "res" else 100000):
            print(f"fit_tf: --{name.replace('_', '-')} must be in [1, {4096 if name == 'res' else 100000}], got {v}",
                  file=sys.stderr)
            return 2
    if not os.path.isfile(HEAD):
        print(f"fit_tf: needs {HEAD} (the CT head; a lone clone has no ../shared)", file=sys.stderr)
        return 2
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    os.makedirs(args.out, exist_ok=True)
    train, held = [f"view{k}" for k in range(8)], 8

    # -- part 1: preint at one voxel, targets from the same renderer -----------------
    hidden = hidden_tf()
    truth = scene(hidden, "preint", 1.0, args.res)
    targets = render_views(truth, range(8))
    ref_held = render_views(truth, [held])[0]
    sc = scene(flat_tf(), "preint", 1.0, args.res)
    start_held = render_views(sc, [held])[0]
    hist, fitted = fit(sc, targets, args.iters, "fit preint", (scene(flat_tf(), "preint", 1.0, args.res), held, ref_held))
    fitted_held = render_views(sc, [held])[0]
    part1 = {"views": len(train), "res": args.res, "iterations": args.iters, "mode": "preint", "step": 1.0,
             "held_out_psnr_start": psnr(start_held, ref_held), "held_out_psnr_final": psnr(fitted_held, ref_held),
             "seconds": hist[-1]["seconds"], "history": hist,
             "first_iteration_at_35dB": next((h["iteration"] for h in hist if (h["held_out_psnr"] or 0) >= 35.0), None),
             "tf_rmse": {"extinction": float(np.sqrt(np.mean((fitted["extinction"] - hidden["extinction"]) ** 2))),
                         "color": float(np.sqrt(np.mean((fitted["color"] - hidden["color"]) ** 2)))}}
    print(f"[fit_tf] part 1: held-out PSNR {part1['held_out_psnr_start']:.1f} -> {part1['held_out_psnr_final']:.1f} dB "
          f"in {args.iters} iterations ({part1['seconds']:.0f} s)", flush=True)

    # -- part 2: two-voxel steps, preint vs post, against a fine-step target -----------
    part2 = {}
    for name, tf_h, points in (("skin_bone", hidden, POINTS), ("peaks", peaks_tf(), PEAKS)):
        fine = scene(tf_h, "post", 1.0 / 16, args.res, points)
        fine_targets = render_views(fine, range(8))
        fine_held = render_views(fine, [held])[0]
        rows = {}
        for mode in ("preint", "post"):
            sc2 = scene(flat_tf(points), mode, 2.0, args.res, points)
            judge = scene(flat_tf(points), "post", 1.0 / 16, args.res, points)     # judges the TF itself
            h2, tf2 = fit(sc2, fine_targets, args.compare_iters, f"{name}: fit {mode} @2", (judge, held, fine_held))
            own = psnr(render_views(sc2, [held])[0], fine_held)
            rows[mode] = {"history": h2, "held_out_psnr_fine_render": h2[-1]["held_out_psnr"],
                          "held_out_psnr_own_render": own, "seconds": h2[-1]["seconds"],
                          "seconds_per_iteration": h2[-1]["seconds"] / args.compare_iters,
                          "tf_rmse": {"extinction": float(np.sqrt(np.mean((tf2["extinction"] - tf_h["extinction"]) ** 2))),
                                      "color": float(np.sqrt(np.mean((tf2["color"] - tf_h["color"]) ** 2)))}}
            print(f"[fit_tf] part 2, {name}, {mode} at 2 voxels: the fitted TF renders the held-out view to "
                  f"{rows[mode]['held_out_psnr_fine_render']:.1f} dB (fine-step), its own render {own:.1f} dB, "
                  f"{rows[mode]['seconds']:.0f} s", flush=True)
        # time to a common quality: the first recorded iteration at the worse method's final PSNR
        level = min(rows[m]["held_out_psnr_fine_render"] for m in rows)
        for m in list(rows):
            first = next((h for h in rows[m]["history"] if (h["held_out_psnr"] or 0) >= level - 1e-9), None)
            rows[m]["seconds_to_common_psnr"] = first["seconds"] if first else None
        rows["common_psnr_db"] = level
        part2[name] = rows

    with open(os.path.join(args.out, "fit.json"), "w") as f:
        json.dump({"part1": part1, "part2": part2}, f, indent=1)
    figures(args.out, part1, part2, hidden, fitted, ref_held, start_held, fitted_held)
    print(f"[fit_tf] wrote {args.out}")
    return 0


def figures(out, part1, part2, hidden, fitted, ref_held, start_held, fitted_held):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("[fit_tf] matplotlib missing (pip install .[figures]): no figures", file=sys.stderr)
        return
    show = lambda im: np.clip(np.asarray(im), 0, 1) ** (1 / 2.2)
    h = [x for x in part1["history"] if x["loss"] is not None]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].semilogy([x["iteration"] for x in h], [x["loss"] for x in h])
    ax[0].set(xlabel="iteration", ylabel="training loss (MSE, 8 views)")
    ax[1].plot([x["iteration"] for x in part1["history"]], [x["held_out_psnr"] for x in part1["history"]], label="preint, 1 voxel")
    ax[1].axhline(35, color="grey", ls=":", lw=1)
    ax[1].set(xlabel="iteration", ylabel="held-out PSNR (dB)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "curves.png"), dpi=120)
    fig, ax = plt.subplots(1, 3, figsize=(9, 3.2))
    for a, im, t in zip(ax, (ref_held, start_held, fitted_held),
                        ("target (hidden TF)", f"start: {part1['held_out_psnr_start']:.1f} dB",
                         f"fitted: {part1['held_out_psnr_final']:.1f} dB")):
        a.imshow(show(im), origin="upper")
        a.set_title(t, fontsize=9)
        a.axis("off")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "before_after.png"), dpi=120)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(POINTS, hidden["extinction"], "k-", label="hidden")
    ax[0].plot(POINTS, fitted["extinction"], "r--", label="fitted")
    ax[0].set(xlabel="s", ylabel="extinction")
    ax[0].legend()
    for c, col in enumerate("rgb"):
        ax[1].plot(POINTS, hidden["color"][:, c], col + "-")
        ax[1].plot(POINTS, fitted["color"][:, c], col + "--")
    ax[1].set(xlabel="s", ylabel="colour (solid hidden, dashed fitted)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "tf.png"), dpi=120)
    fig, ax = plt.subplots(len(part2), 2, figsize=(9, 3.0 * len(part2)), squeeze=False)
    for r, (name, rows) in enumerate(part2.items()):
        for m in ("preint", "post"):
            hh = rows[m]["history"]
            ax[r, 0].plot([x["iteration"] for x in hh], [x["held_out_psnr"] for x in hh], label=f"{m}, 2 voxels")
            ax[r, 1].plot([x["seconds"] for x in hh], [x["held_out_psnr"] for x in hh], label=f"{m}, 2 voxels")
        ax[r, 0].set(xlabel="iteration", ylabel="held-out PSNR (dB)", title=f"{name}: the fitted TF, fine-step render")
        ax[r, 1].set(xlabel="seconds", ylabel="held-out PSNR (dB)")
        ax[r, 0].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "compare.png"), dpi=120)


if __name__ == "__main__":
    sys.exit(main())
