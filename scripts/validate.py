"""Validate every classification against the three references, per scene.

    python scripts/validate.py [--res 64] [--spp 1024] [--steps 2 1 0.5 0.25] [--scenes ...]

For each scene in scenes/ it renders every mode at every step through the scene's own
camera (pixel centres) and compares with
  * the fine-step quadrature (numpy, voxel/64 or finer until the image stops changing):
    relative RMSE, PSNR, FLIP;
  * the delta-tracking emission estimate (`dtemission`, Mitsuba's own free-flight sampling):
    relative RMSE, beside the estimate's own noise (relative RMS of its standard error);
  * Mitsuba's `volpath` on the same scene for the transmittance image T L_bg
    (the mode rendered with emission=false): relative RMSE, beside volpath's noise.
Pre-classification converges to its own model (kappa interpolated between classified
voxels), so its fine-step column uses that model's quadrature and is marked "(own model)".
Writes results/validation.md, results/validation/validation.json and the images used.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
MODES = ("post", "pre", "preint", "preint_nosa", "preint_1d")
SCENES = {
    "phantom": ("phantom.xml", "phantom.npy"),
    "marschner_lobb": ("marschner_lobb.xml", "marschner_lobb.npy"),
    "headsq": ("headsq.xml", None),
}


def log(msg):
    print(msg, flush=True)


def save_png(img, path):
    import mitsuba as mi
    from preint.metrics import srgb
    mi.Bitmap((srgb(img) * 255 + 0.5).astype(np.uint8)).write(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=1024, help="samples per pixel of the Monte-Carlo references")
    ap.add_argument("--steps", type=float, nargs="+", default=[2.0, 1.0, 0.5, 0.25])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--out", default=os.path.join(ROOT, "results"))
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    from preint import metrics, references, synthetic, tables
    from preint.integrator import find_tfmedium

    generated = synthetic.ensure_generated(os.path.join(ROOT, "scenes", "generated"))
    img_dir = os.path.join(args.out, "validation")
    os.makedirs(img_dir, exist_ok=True)
    report = {"res": args.res, "spp": args.spp, "steps": args.steps, "scenes": {}}
    t_start = time.time()

    for name in args.scenes:
        xml, vol = SCENES[name]
        params = {"res": str(args.res)}
        params["volume"] = generated[vol] if vol else os.path.join(SHARED, "headsq.nrrd")
        path = os.path.join(ROOT, "scenes", xml)
        load = lambda **kw: mi.load_file(path, **{**params, **{k: str(v) for k, v in kw.items()}})
        base = load()
        medium = find_tfmedium(base, "validate")
        bg = references.constant_background(base)

        log(f"[{name}] fine-step reference ...")
        fine, T_fine, h, change = references.fine_step_image(base)
        tf_tab = tables.get_table("tf", medium.tf, 256)
        fine_pre = references.fine_step_image(base, h_voxels=h, field="preclassified", tf_table=tf_tab).image
        log(f"[{name}]   voxel/{1 / h:.0f} (last change {change:.1e}); delta-tracking emission, "
            f"{args.spp} spp ...")
        dt, dt_se = references.dtemission_image(base, args.spp, seed=1)
        log(f"[{name}]   volpath transmittance, {args.spp} spp ...")
        vp, vp_se = references.volpath_image(base, args.spp, seed=2)
        rms = lambda a: float(np.sqrt(np.mean(a ** 2)))
        noise_dt = rms(dt_se) / rms(dt)
        noise_vp = rms(vp_se) / rms(vp)
        # The fine-step quadrature and volpath must agree before anything is trusted.
        T_vs_vp = metrics.rel_rmse(T_fine[..., None] * bg, vp)
        fine_vs_dt = metrics.rel_rmse(fine, dt)
        for tag, im in (("ref_fine", fine), ("ref_dtemission", dt), ("ref_volpath", vp)):
            save_png(im, os.path.join(img_dir, f"{name}_{tag}.png"))
        entry = {"fine_step_h_voxels": h, "fine_step_last_change": change, "noise_dtemission": noise_dt, "noise_volpath": noise_vp,
                 "fine_vs_dtemission": fine_vs_dt, "fine_T_vs_volpath": T_vs_vp, "rows": []}

        for mode in MODES:
            for step in args.steps:
                t0 = time.time()
                img = np.array(mi.render(load(classification=mode, step=step)), dtype=np.float64)
                T_img = np.array(mi.render(load(classification=mode, step=step, emission="false")),
                                 dtype=np.float64)
                ref = fine_pre if mode == "pre" else fine
                m = metrics.compare(img, ref)
                row = {"mode": mode, "step": step, "vs_fine": m,
                       "vs_dtemission": metrics.rel_rmse(img, dt),
                       "T_vs_volpath": metrics.rel_rmse(T_img, vp), "seconds": time.time() - t0}
                entry["rows"].append(row)
                save_png(img, os.path.join(img_dir, f"{name}_{mode}_{step:g}.png"))
                log(f"[{name}] {mode:<12} step {step:<5g} rel. RMSE vs fine {m['rel_rmse']:.4f}  "
                    f"FLIP {m['flip']:.4f}  vs DT {row['vs_dtemission']:.4f}  T vs volpath {row['T_vs_volpath']:.4f}")
        report["scenes"][name] = entry

    with open(os.path.join(img_dir, "validation.json"), "w") as f:
        json.dump(report, f, indent=1)
    write_markdown(report, os.path.join(args.out, "validation.md"))
    log(f"wrote {os.path.join(args.out, 'validation.md')} in {time.time() - t_start:.0f} s")
    return 0


def write_markdown(report, path):
    lines = ["# Validation: every classification against three references", "",
             f"Generated by `python scripts/validate.py` ({report['res']}² pixels, pixel centres; "
             f"Monte-Carlo references with {report['spp']} samples per pixel). Do not edit by hand.", "",
             "Columns: relative RMSE, PSNR and ꟻLIP against the **fine-step quadrature** (numpy, "
             "exact TF, step halved until the image stops changing); relative RMSE against the "
             "**delta-tracking emission** estimate (`dtemission`); relative RMSE of the mode's "
             "transmittance image T·L_bg (`emission=false`) against Mitsuba's **`volpath`**. "
             "Each Monte-Carlo reference's own noise (relative RMS of its standard error) is "
             "given per scene: differences below about twice it are noise. `pre` is compared "
             "with the quadrature of its own model (κ and κc interpolated between classified voxels).", ""]
    for name, e in report["scenes"].items():
        lines += [f"## {name}", "",
                  f"- fine-step reference: voxel/{1 / e['fine_step_h_voxels']:.0f}, relative change "
                  f"{e['fine_step_last_change']:.1e} at its last halving",
                  f"- references agree: fine-step vs delta tracking {e['fine_vs_dtemission']:.4f} "
                  f"(noise {e['noise_dtemission']:.4f}); fine-step T·L_bg vs volpath "
                  f"{e['fine_T_vs_volpath']:.4f} (noise {e['noise_volpath']:.4f})", "",
                  "| mode | step [voxels] | rel. RMSE vs fine | PSNR [dB] | ꟻLIP | rel. RMSE vs DT | T: rel. RMSE vs volpath |",
                  "|---|---|---|---|---|---|---|"]
        for r in e["rows"]:
            f = r["vs_fine"]
            mode = r["mode"] + (" (own model)" if r["mode"] == "pre" else "")
            lines.append(f"| {mode} | {r['step']:g} | {f['rel_rmse']:.4f} | {f['psnr']:.1f} | {f['flip']:.4f} "
                         f"| {r['vs_dtemission']:.4f} | {r['T_vs_volpath']:.4f} |")
        lines += ["", f"Images: `results/validation/{name}_*.png`.", ""]
    with open(path, "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
