"""Regenerate every figure under results/fig_*/ (python scripts/make_figures.py).

fig_cost reads results/bench/quality.json: run scripts/bench.py first (or --bench)."""
import argparse
import importlib
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = ["fig_slides", "fig_high_frequency", "fig_convergence", "fig_segment_opacity", "fig_tables", "fig_cost"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", action="store_true", help="run scripts/bench.py --only quality first")
    ap.add_argument("--only", nargs="+", choices=FIGURES)
    args = ap.parse_args(argv)
    if args.bench:
        subprocess.run([sys.executable, os.path.join(HERE, "bench.py"), "--only", "quality"], check=True)
    sys.path.insert(0, HERE)
    failed = []
    for name in args.only or FIGURES:
        t = time.perf_counter()
        print(f"== {name}", flush=True)
        rc = importlib.import_module(name).main()
        print(f"== {name}: {'ok' if not rc else 'FAILED'} in {time.perf_counter() - t:.0f} s", flush=True)
        if rc:
            failed.append(name)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
