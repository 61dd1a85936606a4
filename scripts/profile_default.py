"""Where a default frame's time goes (issue 36): frame times per segment kind against the
minimal marcher, the cost of each phase of a cubic piece by ablation, and the share of
pieces (SIMD lanes) that walk the control points.

    python scripts/profile_default.py [--res 384] [--reps 5] [--out results/profile_default.md]

The scene is the issue's: a smooth random 128^3 volume (Gaussian-filtered noise, seed 1), a
5-point TF, a perspective 384^2 view, ERT off.  An ablation replaces one phase by a stand-in
of no cost (its image is wrong; only its time is read): "no walk" integrates every piece as
one part, "no weights" gives every part constant weights R, M (no table lookup), "no curved
quadrature" gives a thin curved part its mean colour (no exponential, no weight lookup); and
one added cost: the cut reads 8 more floats of a table a piece (what a gathered float costs).  Each
ablation runs in its own process, its frames alternating with the unpatched defaults' (the
stand-in is patched in for its frame only), so its row is a ratio measured side by side.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ABLATIONS = ("no walk", "no cut and no walk", "no weights", "no curved quadrature")
#: The added cost: a piece's cut reads this many more floats of a 128 KiB table, one gather
#: each, added to its result at no effect (what one gathered float costs a piece)
EXTRA_GATHERS = 8
ADDED = f"{EXTRA_GATHERS} more gathered floats a piece"


def smooth_volume(path, n=128, seed=1):
    """Gaussian-filtered white noise (correlation length ~n / 10), normalised to [0, 1]."""
    z = np.random.default_rng(seed).standard_normal((n, n, n))
    k = np.fft.fftfreq(n)
    k2 = k[:, None, None] ** 2 + k[None, :, None] ** 2 + k[None, None, :] ** 2
    v = np.real(np.fft.ifftn(np.fft.fftn(z) * np.exp(-2.0 * k2 * (n / 10.0) ** 2)))
    np.save(path, ((v - v.min()) / (v.max() - v.min())).astype(np.float32))


def patches(ablation):
    """[(owner, attribute, stand-in)]: one phase of a cubic piece replaced by a stand-in of no
    cost (see the module's doc)."""
    import drjit as dr
    import mitsuba as mi
    from preint import classify, exact, weights
    if ablation in ("no walk", "no cut and no walk"):
        def walk_cubic(self, p, D, K, add, state, curved=False, j=None):
            return self._one_part(p, D, K, add, state, curved, j)[1]
        out = [(exact.LinearTF, "walk_cubic", walk_cubic)]
        if ablation == "no cut and no walk":
            def first_crossing(self, p, u_a):       # (u_b, j, p_j, p_j+1): no cut, one interval
                n = dr.width(u_a)
                return dr.full(mi.Float, 1.0, n), dr.zeros(mi.UInt32, n), dr.zeros(mi.Float, n), dr.full(mi.Float, 1.0, n)
            out.append((exact.LinearTF, "first_crossing", first_crossing))
        return out
    if ablation == "no weights":
        def part(kappa_f, kappa_b, D):
            a = weights.one_minus_exp(0.5 * (kappa_f + kappa_b) * D)
            return a, 1.0 - a, dr.full(type(a), 0.5, dr.width(a)), dr.full(type(a), 0.3, dr.width(a))
        return [(exact, "part", part), (weights, "part", part)]
    if ablation == "no curved quadrature":
        def curved(f, b, D, curve, thin=False):          # the mean colour: no exponential, no lookup
            alpha = weights.part_alpha(f[0], b[0], D)
            return alpha * (0.5 * (f[1] + b[1])), alpha
        return [(classify.Preint, "curved_part", staticmethod(curved))]
    if ablation == ADDED:
        table = mi.Float(np.random.default_rng(0).random(1 << 15).astype(np.float32))
        dr.make_opaque(table)
        cut = exact.LinearTF.first_crossing

        def first_crossing(self, p, u_a):
            out = cut(self, p, u_a)
            i = mi.UInt32(dr.clip(p[0] * 30000.0, 0.0, 30000.0))
            extra = sum(dr.gather(mi.Float, table, i + 97 * k) for k in range(EXTRA_GATHERS))
            return (dr.minimum(out[0] + 1e-30 * extra, 1.0),) + tuple(out[1:])
        return [(exact.LinearTF, "first_crossing", first_crossing)]
    raise ValueError(ablation)


def walk_share(sc):
    """The share of the parts of cubic pieces (a piece cut at its control-point crossings is
    several) that leave the fast path (``CubicPieces._one_part``): an s-range that may still
    hold a control point, or a thick part (they take the branch with the extrema and the
    walk), counted in the fast path's test (a scatter_add per part)."""
    import drjit as dr
    import mitsuba as mi
    from preint import exact
    counts = dr.zeros(mi.UInt32, 2)
    # (an earlier tree's fast path: _one_interval)
    name = "_one_part" if hasattr(exact.LinearTF, "_one_part") else "_one_interval"
    orig = getattr(exact.LinearTF, name)

    def counted(self, *args):
        fast, state = orig(self, *args)
        dr.scatter_add(counts, mi.UInt32(1), dr.select(fast, mi.UInt32(0), mi.UInt32(1)))
        return fast, state
    setattr(exact.LinearTF, name, counted)
    try:
        mi.render(sc)
        dr.eval(counts)
    finally:
        setattr(exact.LinearTF, name, orig)
    c = np.array(counts, np.float64)
    return float(c[1] / max(c.sum(), 1.0)), int(c.sum())


def one_process(args):
    """Run in a child: the scenes, the timings (and the ablation, if any) as JSON on stdout."""
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    from benchmarks.common import T4, baseline_frame, interleaved, make_scene, medium_of, write_tf
    import preint  # noqa: F401
    tmp = tempfile.mkdtemp(prefix="preint-profile-")
    vol, tf = os.path.join(tmp, "smooth.npy"), os.path.join(tmp, "tf5.json")
    smooth_volume(vol)
    write_tf(tf, [0, 0.3, 0.5, 0.7, 1.0], [[0, 0, 0], [1, .3, .1], [1, .9, .2], [.2, .6, 1], [1, 1, 1]], [0, 3, 10, 4, 12])
    sensor = {"type": "perspective", "fov": 35,
              "to_world": T4().look_at(origin=[1.8, 1.4, 2.4], target=[0.5, 0.5, 0.5], up=[0, 1, 0])}
    kinds = {"default": {}, "exact cells": {"segments": "cells"}, "exact even": {"segments": "even"},
             "table even": {"segments": "even", "tf_eval": "table"}}
    make = lambda kw: make_scene(vol, tf, dict({"type": "preint", "ert_threshold": 0.0}, **kw), args.res, sensor=sensor)
    if args.child == "kinds":
        scenes = {k: make(v) for k, v in kinds.items()}
        cases = {"minimal marcher": baseline_frame("profile_default", scenes["default"], medium_of(scenes["default"]))}
        cases.update({k: (lambda sc: lambda: mi.render(sc))(sc) for k, sc in scenes.items()})
        st = interleaved(cases, args.reps)
        share, pieces = walk_share(scenes["default"])
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=os.path.dirname(os.path.dirname(os.path.abspath(preint.__file__)))).stdout.strip()
        return {"median_s": {k: v["median_s"] for k, v in st.items()}, "walk_share": share, "pieces": pieces,
                "commit": commit or "?"}
    sc = make({})
    stand_ins = patches(args.child)

    def ablated():
        # the stand-ins in place for this frame only (a frame traces its kernel anew, and the
        # kernel cache holds both), so the two configurations alternate frame by frame
        saved = [(o, n, getattr(o, n)) for o, n, _ in stand_ins]
        for o, n, v in stand_ins:
            setattr(o, n, v)
        try:
            mi.render(sc)
        finally:
            for o, n, v in saved:
                setattr(o, n, v)
    st = interleaved({"default": lambda: mi.render(sc), "ablated": ablated}, args.reps)
    return {"default_s": st["default"]["median_s"], "ablated_s": st["ablated"]["median_s"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=384)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "profile_default.md"))
    ap.add_argument("--base", metavar="TREE", help="also time the configurations with TREE's package "
                    "(a checkout of an earlier commit: git worktree add TREE COMMIT), in its own process")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(one_process(args)))
        return 0

    def run(child, tree=None):
        env = dict(os.environ, PYTHONPATH=os.path.join(os.path.abspath(tree), "plugins")) if tree else None
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", child, "--res", str(args.res),
                              "--reps", str(args.reps)], check=True, capture_output=True, text=True, env=env)
        return json.loads(out.stdout.strip().splitlines()[-1])
    kinds = run("kinds")
    before = run("kinds", args.base) if args.base else None
    ablations = {a: run(a) for a in ABLATIONS}
    added = run(ADDED)
    base = kinds["median_s"]["minimal marcher"]
    L = ["# Where a default frame's time goes", "",
         f"Generated by `python scripts/profile_default.py{' --base TREE' if args.base else ''}` (the issue's scene: "
         f"smooth random 128^3, 5-point TF, perspective {args.res}^2, ERT off; medians of {args.reps} interleaved "
         "frames). Do not edit by hand.", ""]
    head = "| configuration | frame | / minimal marcher |"
    if before:
        head += f" before ({before['commit']}): frame | / its minimal marcher |"
    L += [head, "|" + "---|" * (head.count("|") - 1)]
    for k, v in kinds["median_s"].items():
        row = f"| {k} | {v * 1e3:.0f} ms | {v / base:.2f}x |"
        if before:
            b = before["median_s"]
            row += f" {b[k] * 1e3:.0f} ms | {b[k] / b['minimal marcher']:.2f}x |"
        L.append(row)
    L += ["", f"Parts of the cubic pieces of a default frame (a piece is cut at its control-point crossings): "
          f"{kinds['pieces']}; leaving the fast path (an s-range that may hold a control point, or a "
          f"thick part): {100 * kinds['walk_share']:.2f} %"
          + (f" (before: {before['pieces']} parts, {100 * before['walk_share']:.2f} %)." if before else "."), "",
          "| phase (ablated in its own process) | default | without the phase | the phase's share |", "|---|---|---|---|"]
    for a, r in ablations.items():
        L.append(f"| {a} | {r['default_s'] * 1e3:.0f} ms | {r['ablated_s'] * 1e3:.0f} ms | "
                 f"{100 * (1 - r['ablated_s'] / r['default_s']):.0f} % |")
    per = (added["ablated_s"] - added["default_s"]) / EXTRA_GATHERS
    L += ["", "| added cost (its own process) | default | with it | a gathered float a piece |", "|---|---|---|---|",
          f"| {ADDED} | {added['default_s'] * 1e3:.0f} ms | {added['ablated_s'] * 1e3:.0f} ms | "
          f"{per * 1e3:.1f} ms, {100 * per / added['default_s']:.1f} % of the frame |"]
    text = "\n".join(L) + "\n"
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
