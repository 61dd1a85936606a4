"""Big volumes: byte texels, turntables on Dask workers, bricks."""
import json
import os
import sys
import time

import mitsuba as mi
import numpy as np

from .common import ROOT, SHARED, Case, log, save_plot, yes


def case_big_volumes(ctx):
    """Memory and time of 128^3 .. 1024^3 volumes (Marschner-Lobb as uint8 and uint16 .npy),
    each in a process of its own (peak RSS is per process): load, first and warm 256^2 frame."""
    import subprocess
    folder = os.path.join(ROOT, "scenes", "generated")
    sizes = (64, 128) if ctx["res"] < 512 else (128, 256, 512, 1024)
    rows = []
    runs = [(n, dtype, "preint") for n in sizes for dtype in ("uint8", "uint16")] + [(sizes[-2], "uint16", "pre")]
    for n, dtype, mode in runs:
        r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bigvol.py"), str(n), dtype, folder, mode],
                           capture_output=True, text=True, timeout=1800)
        if r.returncode:
            rows.append({"n": n, "dtype": dtype, "classification": mode, "error": r.stderr.strip().splitlines()[-1:]})
            continue
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        log(f"  big volumes: {rows[-1]}")
    get = lambda n, dt, mode="preint": next((x for x in rows if x["n"] == n and x["dtype"] == dt and "error" not in x
                                             and x.get("classification", "preint") == mode), None)
    checks = {}
    if get(512, "uint16"):
        r = get(512, "uint16")
        checks["512^3 uint16 loaded in <= 3 s"] = r["load_s"] <= 3.0
        checks["512^3 uint16 peak RSS <= 2.5 GiB"] = r["peak_rss_gib"] <= 2.5
        checks["512^3 uint16 first frame <= warm + 2 s"] = r["first_frame_s"] <= r["warm_frame_s"] + 2.0
    if get(1024, "uint8"):
        checks["1024^3 uint8 renders with peak RSS <= 8 GiB"] = get(1024, "uint8")["peak_rss_gib"] <= 8.0
    if get(512, "uint16", "pre"):
        r = get(512, "uint16", "pre")
        checks["512^3 pre set-up (first frame - warm) <= 5 s"] = r["first_frame_s"] - r["warm_frame_s"] <= 5.0
    return {"rows": rows, "checks": checks, "pass": bool(checks) and all(checks.values())}


def case_turntable(ctx):
    """A 36-frame CT-head turntable at 512^2 through `preint animate`: one process against
    two Dask workers on this (2-core) machine; wall time of the whole command, start-up and
    scene loading included, and frames bit for bit the same."""
    import subprocess
    import shutil
    n, res = (6, 128) if ctx["res"] < 512 else (36, ctx["res"])
    scene = os.path.join(ROOT, "scenes", "headsq.xml")
    out = {}
    for label, extra in (("one process", []), ("two Dask workers", ["--workers", "2"])):
        folder = os.path.join(ctx["tmp"], label.replace(" ", "_"))
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "preint_cli", "animate", scene, "--turntable", str(n),
                            "-o", os.path.join(folder, "f_%03d.exr"), "-D", f"res={res}",
                            "-D", f"volume={os.path.join(SHARED, 'headsq.nrrd')}", *extra],
                           capture_output=True, text=True, timeout=1800)
        wall = time.perf_counter() - t
        out[label] = {"seconds": wall, "frames_per_second": n / wall, "rc": r.returncode,
                      "stderr_tail": r.stderr.strip().splitlines()[-1:] if r.returncode else []}
    a, b = (os.path.join(ctx["tmp"], k.replace(" ", "_")) for k in out)
    same = all(np.array_equal(np.array(mi.Bitmap(os.path.join(a, f"f_{k:03d}.exr"))),
                              np.array(mi.Bitmap(os.path.join(b, f"f_{k:03d}.exr")))) for k in range(n))
    return {"frames": n, "pixels": f"{res}x{res}", "runs": out, "frames_identical": same,
            "speedup_two_workers": out["one process"]["seconds"] / out["two Dask workers"]["seconds"]}


def case_bricks(ctx):
    """Issue 27: a volume's texels in 1 or 2 bytes, and volumes as bricks on Dask workers;
    each measurement in a process of its own (peak RSS is per process), bigvol.py's
    Marschner-Lobb volumes, 256^2.  (1) 1024^3 uint8 in one process, bytes against float32
    texels (the layout before), A B A B; (2) 1024^3 float32 (4 GiB) as 8 bricks on two
    workers limited to 3 GiB, against one process; (3) 2048^3 uint8 (8 GiB) as 8 bricks on
    two workers limited to 5 GiB."""
    import subprocess
    folder = os.path.join(ROOT, "scenes", "generated")
    small = ctx["res"] < 512
    n1, n2 = (128, 256) if small else (1024, 2048)

    def run(script, *args):
        r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", script), *map(str, args)],
                           capture_output=True, text=True, timeout=3600)
        if r.returncode:
            return {"error": r.stderr.strip().splitlines()[-3:]}
        row = json.loads(r.stdout.strip().splitlines()[-1])
        log(f"  bricks: {script} {args[:2]}: {row}")
        return row
    one = {"bytes": [], "float32": []}
    for _ in range(2):
        for storage in ("auto", "float32"):
            one["bytes" if storage == "auto" else "float32"].append(run("bigvol.py", n1, "uint8", folder, "preint", storage))
    med = lambda rows, k: float(np.median([r[k] for r in rows if "error" not in r])) if all(
        "error" not in r for r in rows) else float("nan")
    ref_img, brick_img = os.path.join(folder, "ref_f32.npy"), os.path.join(folder, "bricks_f32.npy")
    f32_one = run("bigvol.py", n1, "float32", folder, "preint", "auto", ref_img)
    f32_bricks = run("brickvol.py", n1, "float32", folder, 2, 2, "3GiB", brick_img)
    diff = float(np.abs(np.load(ref_img) - np.load(brick_img)).max()) if "error" not in f32_bricks and \
        "error" not in f32_one else float("nan")
    gen = run("bigvol.py", n2, "uint8", folder, "write")
    u8_bricks = run("brickvol.py", n2, "uint8", folder, 2, 2, "5GiB") if "error" not in gen else gen
    summary = {
        "one_process_uint8": {"n": n1, "peak_rss_gib_bytes": med(one["bytes"], "peak_rss_gib"),
                              "peak_rss_gib_float32": med(one["float32"], "peak_rss_gib"),
                              "first_frame_s_bytes": med(one["bytes"], "first_frame_s"),
                              "first_frame_s_float32": med(one["float32"], "first_frame_s"),
                              "warm_frame_s_bytes": med(one["bytes"], "warm_frame_s"),
                              "warm_frame_s_float32": med(one["float32"], "warm_frame_s")},
        "float32_bricks": {"one_process": f32_one, "bricks": f32_bricks, "max_abs_diff": diff},
        "uint8_2048_bricks": u8_bricks}
    o = summary["one_process_uint8"]
    checks = {}
    if not small:
        checks["1024^3 uint8 one process: peak <= 2.5 GiB"] = o["peak_rss_gib_bytes"] <= 2.5
        checks["1024^3 uint8 first frame <= 1.3x float32 texels'"] = \
            o["first_frame_s_bytes"] <= 1.3 * o["first_frame_s_float32"]
        checks["4 GiB float32, 8 bricks, 2 workers: no worker above 3 GiB"] = "error" not in f32_bricks and \
            max(f32_bricks["worker_peak_rss_gib"]) <= 3.0
        checks["4 GiB float32 bricks = one process to 1e-5"] = diff <= 1e-5
        checks["2048^3 uint8 as bricks renders, workers within 24 GiB together"] = "error" not in u8_bricks and \
            sum(u8_bricks["worker_peak_rss_gib"]) + u8_bricks["client_peak_rss_gib"] <= 24.0
    return {"rows": one, **summary, "checks": checks, "pass": bool(checks) and all(checks.values())}


def rows_big_volumes(r):
    """The summary table's rows of case big_volumes."""
    L = []
    for x in r["rows"]:
        if "error" in x:
            L.append(f"| big volume {x['n']}^3 {x['dtype']} | failed: {x['error']} | - | **no** |")
            continue
        target, holds = "report", "-"
        mode = x.get("classification", "preint")
        if mode == "pre":
            setup = x["first_frame_s"] - x["warm_frame_s"]
            target, holds = f"pre set-up (first - warm: {setup:.2f} s) <= 5 s at 512^3", yes(setup <= 5) if x["n"] == 512 else "-"
        elif (x["n"], x["dtype"]) == (512, "uint16"):
            ok = x["load_s"] <= 3 and x["peak_rss_gib"] <= 2.5 and x["first_frame_s"] <= x["warm_frame_s"] + 2
            target, holds = "load <= 3 s, peak <= 2.5 GiB, first <= warm + 2 s", yes(ok)
        elif (x["n"], x["dtype"]) == (1024, "uint8"):
            target, holds = "peak <= 8 GiB", yes(x["peak_rss_gib"] <= 8)
        L.append(f"| big volume {x['n']}^3 {x['dtype']} ({x['file_gib']:.2f} GiB file), {mode}, 256² frames | load "
                 f"{x['load_s']:.2f} s, first frame {x['first_frame_s']:.2f} s, warm {x['warm_frame_s']:.2f} s, "
                 f"peak RSS {x['peak_rss_gib']:.2f} GiB | {target} | {holds} |")
    return L


def plot_big_volumes(r, plt, out):
    """Case big_volumes's plot into ``out``: the file names written."""
    rows = [x for x in r.get("rows", []) if "error" not in x]
    if not (rows):
        return []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for dtype in ("uint8", "uint16"):
        sel = sorted((r for r in rows if r["dtype"] == dtype and r.get("classification", "preint") == "preint"),
                     key=lambda r: r["n"])
        vox = [r["n"] ** 3 for r in sel]
        for key, style in (("load_s", "o-"), ("first_frame_s", "s--"), ("warm_frame_s", "^:")):
            ax[0].loglog(vox, [r[key] for r in sel], style, label=f"{dtype}: {key[:-2].replace('_', ' ')}")
        ax[1].loglog(vox, [r["peak_rss_gib"] for r in sel], "o-", label=f"{dtype}: peak RSS")
        ax[1].loglog(vox, [r["file_gib"] for r in sel], "x:", label=f"{dtype}: file")
    ax[0].set_xlabel("voxels"), ax[0].set_ylabel("seconds (256² frames)"), ax[0].legend(fontsize=7)
    ax[1].set_xlabel("voxels"), ax[1].set_ylabel("GiB"), ax[1].legend(fontsize=7)
    ax[0].set_title("big volumes: time"), ax[1].set_title("big volumes: memory (one process each)")
    return save_plot(fig, out, "big_volumes.png")


def rows_turntable(r):
    """The summary table's rows of case turntable."""
    L = []
    one, two = r["runs"]["one process"], r["runs"]["two Dask workers"]
    L.append(f"| {r['frames']}-frame CT-head turntable, {r['pixels']}, `preint animate` | one process "
             f"{one['frames_per_second']:.1f} frames/s, two Dask workers {two['frames_per_second']:.1f} frames/s "
             f"({r['speedup_two_workers']:.2f}x; 2 cores, each worker loads the scene), frames identical: "
             f"{'yes' if r['frames_identical'] else 'no'} | report | - |")
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "big_volumes": Case(case_big_volumes, rows_big_volumes, plot_big_volumes),
    "turntable": Case(case_turntable, rows_turntable, None),
    "bricks": Case(case_bricks, None, None),
}
