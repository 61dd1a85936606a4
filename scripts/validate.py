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
Then light in the volume against volpath with max_depth 2 (exactly single scattering and
surfaces' direct light, the same tfmedium, emission off, a black environment): single
scattering on Marschner-Lobb and on the CT head, a diffuse sphere inside a translucent
volume and one behind it: every mode and step, relative RMSE against volpath beside its noise,
and chi^2 per pixel (--no-light skips this part).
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
    ap.add_argument("--no-light", action="store_true", help="skip scattering and surfaces against volpath")
    args = ap.parse_args(argv)

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    from preint import metrics, references, synthetic, tables
    from preint.scene import find_tfmedium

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

    if not args.no_light:
        report["light"] = validate_light(args, generated, img_dir)
    with open(os.path.join(img_dir, "validation.json"), "w") as f:
        json.dump(report, f, indent=1)
    write_markdown(report, os.path.join(args.out, "validation.md"))
    log(f"wrote {os.path.join(args.out, 'validation.md')} in {time.time() - t_start:.0f} s")
    return 0


def light_scene(kind, generated, res, mode="preint", step=1.0):
    """The scenes of the light section: (scene, description)."""
    import mitsuba as mi
    from preint.tf import TransferFunction
    T = mi.ScalarTransform4f
    tf_dir = os.path.join(ROOT, "scenes", "generated")
    cube = T().translate([0.5] * 3) @ T().scale(0.5)
    cam = lambda origin, target, fov=40: {
        "type": "perspective", "fov": fov, "to_world": T().look_at(origin=origin, target=target, up=[0, 0, 1]),
        "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
        "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}
    integ = {"type": "preint", "classification": mode, "step_size": step, "emission": False}
    if kind in ("ml_scatter", "sphere_inside", "sphere_behind"):
        tf = os.path.join(tf_dir, f"validate_{kind}.json")
        TransferFunction([0, 0.4, 1], [[0, 0, 0]] * 3, [0, 2.0, 5.0] if kind == "ml_scatter" else [0, 0.5, 1.5],
                         albedo=[[0.9, 0.7, 0.5], [0.8, 0.8, 0.8], [0.6, 0.9, 0.3]] if kind == "ml_scatter" else None
                         ).save(tf)
        d = {"type": "scene",
             "integrator": dict(integ, scattering="single") if kind == "ml_scatter" else integ,
             "volume": {"type": "tfmedium", "filename": generated["marschner_lobb.npy"], "transfer_function": tf},
             "cube": {"type": "cube", "to_world": cube, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "volume"}}}
        if kind == "ml_scatter":
            d["sensor"] = cam([1.6, -1.2, 1.4], [0.5, 0.5, 0.5])
            d["sun"] = {"type": "directional", "direction": [-0.5, 0.3, -0.8], "irradiance": {"type": "rgb", "value": [3, 3, 3]}}
            return mi.load_dict(d), "Marschner-Lobb, albedo 0.5-0.9, a directional light, isotropic phase"
        inside = kind == "sphere_inside"
        d["sensor"] = cam([0.5, -1.3, 0.6], [0.5, 0.8, 0.5], 30)
        d["ball"] = {"type": "sphere", "center": [0.5, 0.5, 0.5] if inside else [0.5, 1.6, 0.5],
                     "radius": 0.22 if inside else 0.45,
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.6, 0.4]}}}
        if inside:
            d["ball"]["exterior"] = {"type": "ref", "id": "volume"}
            d["sun"] = {"type": "directional", "direction": [-0.3, 0.6, -0.7], "irradiance": {"type": "rgb", "value": [2, 2, 2]}}
        else:
            d["lamp"] = {"type": "point", "position": [1.6, -1.0, 1.8], "intensity": {"type": "rgb", "value": [6, 6, 6]}}
        return mi.load_dict(d), (f"a diffuse sphere {'inside' if inside else 'behind'} the translucent "
                                 f"Marschner-Lobb volume, a {'directional' if inside else 'point'} light")
    # the CT head lit from the side, Henyey-Greenstein g = 0.3, albedo 0.8
    sc = mi.load_dict({
        "type": "scene", "integrator": dict(integ, scattering="single"),
        "sensor": dict(cam([-1.3, -1.7, 0.1], [0.5, 0.5, 0.34], 30),
                       to_world=T().look_at(origin=[-1.3, -1.7, 0.1], target=[0.5, 0.5, 0.34], up=[0, 0, -1])),
        "sun": {"type": "directional", "direction": [1.0, -0.3, -0.2], "irradiance": {"type": "rgb", "value": [3, 3, 3]}},
        "volume": {"type": "tfmedium", "filename": os.path.join(SHARED, "headsq.nrrd"), "bits": 12,
                   "transfer_function": os.path.join(ROOT, "scenes", "tf", "ct_skin_bone.json"), "phase": {"type": "hg", "g": 0.3}},
        "cube": {"type": "cube", "to_world": T().scale([1.0, 1.0, 0.68115]) @ cube, "bsdf": {"type": "null"},
                 "interior": {"type": "ref", "id": "volume"}}})
    params = mi.traverse(sc)
    params["volume.tf_albedo"] = mi.TensorXf(np.full(np.array(params["volume.tf_albedo"]).shape, 0.8, np.float32))
    params.update()
    return sc, "the CT head, albedo 0.8, a directional light from the side, Henyey-Greenstein g = 0.3"


def validate_light(args, generated, img_dir):
    """Every mode and step against volpath max_depth 2 in the light scenes."""
    import mitsuba as mi
    from preint import references
    kinds = ["ml_scatter", "sphere_inside", "sphere_behind"] + (["head_scatter"] if os.path.isfile(
        os.path.join(SHARED, "headsq.nrrd")) else [])
    out = {}
    for kind in kinds:
        base, what = light_scene(kind, generated, args.res)
        log(f"[light] {kind}: volpath max_depth 2, {args.spp} spp ...")
        vp, se = references.mc_image(base, mi.load_dict({"type": "volpath", "max_depth": 2}), args.spp, seed=5)
        vp, se = vp[..., :3], se[..., :3]
        lit = vp.mean(-1) > 0.01
        rms = lambda a: float(np.sqrt(np.mean(a ** 2)))
        entry = {"scene": what, "volpath_rel_noise": rms(se[lit]) / rms(vp[lit]), "lit_pixels": int(lit.sum()), "rows": []}
        save_png(vp, os.path.join(img_dir, f"light_{kind}_volpath.png"))
        for mode in MODES:
            for step in args.steps:
                img = np.array(mi.render(light_scene(kind, generated, args.res, mode, step)[0]), dtype=np.float64)[..., :3]
                z = (img - vp)[lit] / np.maximum(se[lit], 1e-4)
                row = {"mode": mode, "step": step, "rel_rmse_vs_volpath": rms((img - vp)[lit]) / rms(vp[lit]),
                       "chi2_per_pixel": float(np.mean(z ** 2))}
                entry["rows"].append(row)
                log(f"[light] {kind} {mode:<12} step {step:<5g} rel. RMSE vs volpath {row['rel_rmse_vs_volpath']:.4f} "
                    f"(noise {entry['volpath_rel_noise']:.4f}), chi^2 {row['chi2_per_pixel']:.2f}")
        save_png(img, os.path.join(img_dir, f"light_{kind}_preint_1d.png"))
        out[kind] = entry
    return out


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
    if report.get("light"):
        lines += ["## Light in the volume against volpath (max_depth 2)", "",
                  "Emission off, a black environment: single scattering (`scattering=\"single\"`, the "
                  "default shadow grid) and surfaces' direct light against Mitsuba's `volpath` with "
                  "`max_depth` 2 on the same `tfmedium` (its σ_s = albedo κ, its phase function). Columns: "
                  "relative RMSE over the lit pixels beside volpath's own noise, and χ² per pixel "
                  "(≈ 1 where the difference is volpath's noise; above it, the step's error shows).", ""]
        for kind, e in report["light"].items():
            lines += [f"### {e['scene']}", "", f"volpath noise (relative RMS of its standard error): "
                      f"{e['volpath_rel_noise']:.4f}; {e['lit_pixels']} lit pixels.", "",
                      "| mode | step [voxels] | rel. RMSE vs volpath | χ² per pixel |", "|---|---|---|---|"]
            for r in e["rows"]:
                lines.append(f"| {r['mode']} | {r['step']:g} | {r['rel_rmse_vs_volpath']:.4f} | {r['chi2_per_pixel']:.2f} |")
            lines += ["", f"Images: `results/validation/light_{kind}_*.png`.", ""]
    with open(path, "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
