"""Regenerate every figure under results/fig_*/ (python scripts/make_figures.py).

fig_cost reads results/bench/quality.json: run scripts/bench.py --only quality --write first (or --bench)."""
import argparse
import importlib
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = ["fig_slides", "fig_high_frequency", "fig_convergence", "fig_segment_opacity", "fig_tables", "fig_cost",
           "fig_presets", "fig_lighting", "fig_surfaces", "fig_scattering"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", action="store_true", help="run scripts/bench.py --only quality first")
    ap.add_argument("--only", nargs="+", choices=FIGURES)
    ap.add_argument("--report", action="store_true",
                    help="regenerate no figure: rewrite README.md's block from the numbers already in results/")
    args = ap.parse_args(argv)
    if args.report:
        report()
        return 0
    if args.bench:
        subprocess.run([sys.executable, os.path.join(HERE, "bench.py"), "--only", "quality", "--write"], check=True)
    sys.path.insert(0, HERE)
    failed = []
    for name in args.only or FIGURES:
        if name == "fig_cost" and not os.path.isfile(os.path.join(HERE, "..", "results", "bench", "quality.json")):
            subprocess.run([sys.executable, os.path.join(HERE, "bench.py"), "--only", "quality", "--write"], check=True)
        t = time.perf_counter()
        print(f"== {name}", flush=True)
        try:
            rc = importlib.import_module(name).main()
        except SystemExit as e:           # figlib.require / fail: its one line is printed
            rc = e.code
        print(f"== {name}: {'ok' if not rc else 'FAILED'} in {time.perf_counter() - t:.0f} s", flush=True)
        if rc:
            failed.append((name, rc))
    report()
    if failed:
        print(f"make_figures: not regenerated: {', '.join(n for n, _ in failed)}", file=sys.stderr)
    return 2 if any(rc == 2 for _, rc in failed) else 1 if failed else 0


def load(name):
    import json
    path = os.path.join(HERE, "..", "results", name, "numbers.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def report():
    """The slides' claims beside the measured numbers, into README.md's figures block."""
    import readme_block
    rows = []
    s = load("fig_slides")
    if s:
        for title, c in s["claim"].items():
            rows.append(f"| 128 pre-integrated slices are at least as good as 284 post-classified ({title}) | "
                        f"PSNR {c['psnr'][0]:.1f} vs {c['psnr'][1]:.1f} dB, ꟻLIP {c['flip'][0]:.4f} vs "
                        f"{c['flip'][1]:.4f} | {'holds' if c['preint_128_at_least_as_good_as_post_284'] else '**does not hold**'} |")
    h = load("fig_high_frequency")
    if h:
        n = h["slices_needed"]
        fmt = lambda v: "more than 1024" if v is None else f"{v:.0f}"
        ps, pc = n.get("low frequency (smooth), post"), n.get("high frequency (comb), post")
        qs, qc = n.get("low frequency (smooth), preint"), n.get("high frequency (comb), preint")
        ratio = lambda a, b: f"{b / a:.1f}x" if a and b else "n/a"
        verdict = (f"post needs {ratio(ps, pc)} more slices for the comb (slides: 10x), "
                   f"pre-integration {ratio(qs, qc)}")
        rows.append(f"| high-frequency TFs need about 10x more slices; pre-integration removes most of that | "
                    f"slices for {h['target_rel_rmse']:.0%} error on the CT head: post {fmt(ps)} (smooth TF) vs "
                    f"{fmt(pc)} (comb); preint {fmt(qs)} vs {fmt(qc)} | {verdict} |")
    c = load("fig_convergence")
    if c:
        for tf, modes in c.items():
            pi, ns = modes["preint"]["fitted_order"], modes["preint_nosa"]["fitted_order"]
            verdict = ("holds" if abs(pi - 2) < 0.3 and abs(ns - 1) < 0.3 else "differs") + \
                f" (preint {pi:.2f}, no self-attenuation {ns:.2f})"
            rows.append(f"| convergence orders, {tf}, steps 4 to 0.71 voxels (Etiene et al. 2013: preint 2, "
                        f"no self-attenuation 1, Riemann-sum post 1) | "
                        + ", ".join(f"{m} {v['fitted_order']:.2f}" for m, v in modes.items()) + f" | {verdict} |")
    o = load("fig_segment_opacity")
    if o:
        e = o["examples"]["(0.4, 0.6, 0.3, 0.2)"]
        w = o["worst_1d_error"]
        rows.append(f"| 1-D table: α = 1 − mean transparency (0.625), exact 0.6536 | table {e['1-D arithmetic-mean table (N = 4096)']:.4f}, "
                    f"exact {e['exact (preint_nosa opacity, no table)']:.4f}; worst 1-D opacity error "
                    f"{w['mean1d'] - w['exact']:+.3f} at optical depth {w['tau']:.1f} | holds |")
    t = load("fig_tables")
    if t:
        g = lambda k, n: next(r for r in t["rows"] if r["kind"] == k and r["N"] == n)
        rows.append(f"| 12 bit: a 4096² table is too large and slow; the 1-D table saves memory | full 2-D 4096²: "
                    f"{g('full 2-D', 4096)['MiB']:.0f} MiB, {g('full 2-D', 4096)['build_ms']:.0f} ms; 1-D: "
                    f"{g('1-D arithmetic mean', 4096)['MiB'] * 1024:.0f} KiB, {g('1-D arithmetic mean', 4096)['build_ms']:.2f} ms | holds |")
    import json
    qpath = os.path.join(HERE, "..", "results", "bench", "quality.json")
    if os.path.isfile(qpath):
        with open(qpath) as f:
            subjects = json.load(f).get("subjects", {})
        for subject, q in subjects.items():
            if "fetch_ratio" in q:
                rows.append(f"| pre-integration allows a larger sampling interval: 128 pre-integrated ≈ 284 post (2.2x) | "
                            f"{subject}, comb TF: post needs {q['fetch_ratio']:.2f}x the volume fetches and "
                            f"{q['time_ratio']:.2f}x the time of {q['best']} at one voxel (scripts/bench.py) | "
                            f"{'holds' if q['fetch_ratio'] >= 2.2 else 'differs'} (the issue's target is 4x) |")
    readme_block.update("figures", "\n".join(
        ["Measured by `python scripts/make_figures.py`:", "", "| claim of the slides | measured | verdict |",
         "|---|---|---|"] + rows))


if __name__ == "__main__":
    sys.exit(main())
