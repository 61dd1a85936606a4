"""Tables and TF edits: build times and memory of the classification tables, and what a
TF edit costs a frame."""
import os
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from preint import tables
from preint.tf import TransferFunction

from .common import ROOT, SMOOTH, Case, head_scene, interleaved, medium_of, preint_int, save_plot, yes


def case_tables(ctx):
    """Build time and memory of every table kind for N up to 4096."""
    tf = TransferFunction(**SMOOTH)
    d = 1.0 / 256
    builders = {"full2d": lambda n: tables.full2d_table(tf, n, d),
                "nosa2d": lambda n: tables.nosa2d_table(tf, n, d),
                "nosa (1-D integral functions)": lambda n: tables.nosa_table(tf, n),
                "mean1d (1-D arithmetic mean)": lambda n: tables.mean1d_table(tf, n, d)}
    rows = []
    for n in (256, 512, 1024, 2048, 4096):
        for kind, build in builders.items():
            reps = 2 if (n >= 2048 and "2d" in kind) else ctx["reps"] + 2
            build(n)  # warm-up (Dr.Jit traces and compiles the 2-D builder once per N)
            times = []
            for _ in range(reps):
                t = time.perf_counter()
                build(n)
                dr.sync_thread()
                times.append(time.perf_counter() - t)
            nbytes = tables.table_bytes("full2d" if "2d" in kind else "tf", n)
            rows.append({"kind": kind, "N": n, "median_ms": 1e3 * statistics.median(times),
                         "bytes": nbytes})
    get = lambda k, n: next(r["median_ms"] for r in rows if r["kind"] == k and r["N"] == n)
    checks = {"full2d 256^2 < 10 ms": get("full2d", 256) < 10, "full2d 1024^2 < 200 ms": get("full2d", 1024) < 200,
              "1-D tables at 4096 < 1 ms": max(get("nosa (1-D integral functions)", 4096),
                                               get("mean1d (1-D arithmetic mean)", 4096)) < 1}
    return {"rows": rows, "checks": checks, "pass": all(checks.values())}


def case_tf_edit(ctx):
    """Scene parameters: a TF edit (a comb peak moved: colour and extinction) + params.update()
    + against a plain frame, every mode, tables 256 and 1024 (CT head, 512^2); the
    4096^2 full table rebuilt; a new volume of the same shape through params."""
    from preint.tf import TransferFunction as TF
    res = ctx["res"]
    tf_path = os.path.join(ROOT, "scenes", "tf", "comb.json")
    base = TF.from_json(tf_path)
    key = "cube.interior_medium."
    rows = []
    built = []                       # (kind, bytes) of every table built during the edits
    real_get = tables.get_table

    def counting_get(kind, *a, **kw):
        t = real_get(kind, *a, **kw)
        built.append((kind, int(np.asarray(t).nbytes)))
        return t
    for n in (None, 256, 1024):      # None: the exact TF (the default), no table
        for mode in ("post", "pre", "preint", "preint_nosa", "preint_1d"):
            sc = head_scene(tf_path, preint_int(mode, 1.0, **({} if n is None else {"table_size": n})), res)
            params = mi.traverse(sc)
            frame = [0]

            def edit(kind):
                # "peaks": every inner control point moves, as a TF editor's drag does (new
                # tables, new empty cells); "colour": a colour change (new tables only)
                frame[0] += 1
                shift = 0.002 * (1 + frame[0] % 7)
                if kind == "peaks":
                    pts = base.points.copy()
                    pts[1:-1] = np.clip(pts[1:-1] + shift, 1e-6, 1 - 1e-6)
                    params[key + "tf_points"] = mi.TensorXf(pts.astype(np.float32))
                else:
                    params[key + "tf_color"] = mi.TensorXf((base.color * (1 - shift)).astype(np.float32))
                params.update()
                mi.render(sc)
            mi.render(sc)
            del built[:]
            tables.get_table = counting_get
            try:
                st = interleaved({"frame": lambda: mi.render(sc), "peaks": lambda: edit("peaks"),
                                  "colour": lambda: edit("colour")}, 2 * ctx["reps"])
            finally:
                tables.get_table = real_get
            largest = max([b for _, b in built], default=0) if n is None else None
            for kind in ("peaks", "colour"):
                rows.append({"mode": mode, "table_size": n or "exact", "edit": kind, "frame_s": st["frame"]["median_s"],
                             "edit_s": st[kind]["median_s"], "ratio": st[kind]["median_s"] / st["frame"]["median_s"],
                             "largest_table_built_bytes": largest})
    t4096 = full2d_rebuild(base)
    st, vol_ratio = new_volume_cost(ctx, tf_path, key)
    get = lambda n: max(r["ratio"] for r in rows if r["table_size"] == n)
    exact_built = max(r["largest_table_built_bytes"] for r in rows if r["table_size"] == "exact")
    checks = {"TF edit <= 1.05x a frame with the exact TF, the default (every mode, both edits)": get("exact") <= 1.05,
              "no table over 1 MiB built per edit with the exact TF": exact_built <= 2**20,
              "TF edit <= 1.3x a frame at table 256 (every mode, both edits)": get(256) <= 1.3,
              "TF edit <= 2x a frame at table 1024 (every mode, both edits)": get(1024) <= 2.0,
              "4096^2 full table rebuilt <= 0.6 s": t4096 <= 0.6,
              "new volume <= 2x a frame + the grid build": vol_ratio <= 1.0}
    return {"pixels": f"{res}x{res}", "rows": rows, "full2d_4096_rebuild_s": t4096,
            "new_volume": {"timings": st, "ratio_to_2_frames_plus_grid": vol_ratio},
            "checks": checks, "pass": all(checks.values())}


def full2d_rebuild(base):
    """Median seconds of the largest full table (4096^2) rebuilt after a TF change."""
    times = []
    for k in range(3):
        tf = base.scaled(1.0 + 0.1 * k)
        t = time.perf_counter()
        tables.full2d_table(tf, 4096, 1.0 / 256)
        dr.sync_thread()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def new_volume_cost(ctx, tf_path, key):
    """(timings, ratio): a new volume of the same shape through params + a frame, against two
    frames and the macro grid's build."""
    # float32 texels: only they publish ``data`` (the 12-bit head is stored as bytes by default)
    sc = head_scene(tf_path, preint_int("preint", 1.0), ctx["res"], voxel_storage="float32")
    params = mi.traverse(sc)
    s0 = np.array(params[key + "data"])
    versions = [mi.TensorXf(np.clip(s0 * (1.0 + 0.01 * k), 0, 1).astype(np.float32)) for k in range(1, 4)]
    from preint.macrogrid import MacroGrid, blocks_for
    med = medium_of(sc)
    block = blocks_for(med.voxel_edges, None, med.scalar.shape)
    counter = [0]

    def new_volume():
        counter[0] += 1
        params[key + "data"] = versions[counter[0] % len(versions)]
        params.update()
        mi.render(sc)
    mi.render(sc)
    positive = sc.integrator().classifiers.current[1].positive_bins

    def grid_build():      # min/max per cell, then its empty cubes for the TF
        MacroGrid(med.scalar, block).classify(positive)
    st = interleaved({"frame": lambda: mi.render(sc), "new_volume": new_volume,
                      "grid_build": grid_build}, ctx["reps"])
    vol_ratio = st["new_volume"]["median_s"] / (2 * st["frame"]["median_s"] + st["grid_build"]["median_s"])
    return st, vol_ratio


def rows_tables(r):
    """The summary table's rows of case tables."""
    L = []
    get = lambda k, n: next(x["median_ms"] for x in r["rows"] if x["kind"] == k and x["N"] == n)
    L.append(f"| full 2-D table 256² | {get('full2d', 256):.1f} ms | < 10 ms | {yes(get('full2d', 256) < 10)} |")
    L.append(f"| full 2-D table 1024² | {get('full2d', 1024):.0f} ms | < 200 ms | {yes(get('full2d', 1024) < 200)} |")
    one = max(get("nosa (1-D integral functions)", 4096), get("mean1d (1-D arithmetic mean)", 4096))
    L.append(f"| 1-D tables, N = 4096 | {one:.2f} ms | < 1 ms | {yes(one < 1)} |")
    L.append(f"| full 2-D table 4096² (12 bit) | {get('full2d', 4096):.0f} ms, 256 MiB | fits the budget | - |")
    return L


def plot_tables(r, plt, out):
    """Case tables's plot into ``out``: the file names written."""
    rows = r["rows"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for kind in dict.fromkeys(r["kind"] for r in rows):
        sel = [r for r in rows if r["kind"] == kind]
        ax[0].loglog([r["N"] for r in sel], [r["median_ms"] for r in sel], "o-", label=kind)
        ax[1].loglog([r["N"] for r in sel], [r["bytes"] / 2**20 for r in sel], "o-", label=kind)
    ax[0].set_xlabel("N (entries per axis)"), ax[0].set_ylabel("build time [ms]"), ax[0].legend(fontsize=7)
    ax[1].set_xlabel("N"), ax[1].set_ylabel("memory [MiB]")
    return save_plot(fig, out, "tables.png")


def rows_tf_edit(r):
    """The summary table's rows of case tf_edit."""
    L = []
    exact_rows = [x for x in r["rows"] if x["table_size"] == "exact"]
    if exact_rows:
        L.append(f"| TF edit (peaks moved, colour changed) + params.update() + frame over a frame, exact TF (the "
                 f"default), CT head {r['pixels']} | " + ", ".join(f"{x['mode']} {x['edit']} {x['ratio']:.2f}x" for x in exact_rows)
                 + f"; largest table built per edit {max(x['largest_table_built_bytes'] for x in exact_rows)} bytes | "
                 f"<= 1.05x, no table > 1 MiB | {yes(max(x['ratio'] for x in exact_rows) <= 1.05)} |")
    for n, limit in ((256, 1.3), (1024, 2.0)):
        for kind, what in (("peaks", "peaks moved"), ("colour", "colour changed")):
            rs = [x for x in r["rows"] if x["table_size"] == n and x.get("edit", "peaks") == kind]
            worst = max(rs, key=lambda x: x["ratio"])
            L.append(f"| TF edit ({what}) + params.update() + frame over a frame, CT head {r['pixels']}, "
                     f"table {n} | " + ", ".join(f"{x['mode']} {x['ratio']:.2f}x" for x in rs)
                     + f" (frames {min(x['frame_s'] for x in rs) * 1e3:.0f}-{max(x['frame_s'] for x in rs) * 1e3:.0f} ms) "
                     f"| <= {limit}x | {yes(worst['ratio'] <= limit)} |")
    L.append(f"| full 2-D table 4096² rebuilt after a TF change | {r['full2d_4096_rebuild_s']:.2f} s | <= 0.6 s | "
             f"{yes(r['full2d_4096_rebuild_s'] <= 0.6)} |")
    nv = r["new_volume"]
    t = nv["timings"]
    L.append(f"| new volume (same shape) through params + frame | {t['new_volume']['median_s'] * 1e3:.0f} ms vs "
             f"2 frames + grid build (min/max, empty cubes) {(2 * t['frame']['median_s'] + t['grid_build']['median_s']) * 1e3:.0f} ms: "
             f"{nv['ratio_to_2_frames_plus_grid']:.2f} | <= 1 | {yes(nv['ratio_to_2_frames_plus_grid'] <= 1.0)} |")
    return L


#: this family's cases: how each runs, its rows of the summary table, its plot
CASES = {
    "tables": Case(case_tables, rows_tables, plot_tables),
    "tf_edit": Case(case_tf_edit, rows_tf_edit, None),
}
