"""What a default frame costs (issue 36): the defaults ({"type": "preint"}) and the other
segment kinds against the minimal marcher (``scripts/baseline_marcher.py``: one trilinear
fetch and one 256-entry TF read a voxel), unlit and lit, on a dense volume (Marschner-Lobb)
and the CT head, in perspective and orthographic, every configuration of a row interleaved
in one process."""
import os

import mitsuba as mi
import numpy as np

from preint import volume

from .common import SHARED, Case, T4, baseline_frame, interleaved, log, make_scene, medium_of, yes

#: The rows' configurations: name -> integrator properties (ERT off unless named, skipping as
#: the default decides)
KINDS = {
    "default": {},
    "default, ERT on": {"ert_threshold": 1e-3},
    "exact cells": {"segments": "cells"},
    "exact even": {"segments": "even"},
    "table even": {"segments": "even", "tf_eval": "table"},
}
LIT = {"default lit": {"shading": "phong"}, "table even lit": {"shading": "phong", "segments": "even", "tf_eval": "table"}}
SUN = {"sun": {"type": "directional", "direction": [0.3, 0.4, -1.0], "irradiance": {"type": "rgb", "value": [2.0] * 3}}}
#: ERT on may be this much slower than off and count as "never slower": the spread of medians
#: of interleaved frames here (pitfalls.md: single frames vary by +-25 %)
ERT_BAND = 1.02
PERSPECTIVE = {"type": "perspective", "fov": 35,
               "to_world": T4().look_at(origin=[1.8, 1.4, 2.4], target=[0.5, 0.5, 0.5], up=[0, 1, 0])}


def head_float32(ctx):
    """The CT head as float32 in [0, 1] (.npy in the run's folder), or None without ../shared."""
    head = os.path.join(SHARED, "headsq.nrrd")
    if not os.path.isfile(head):
        return None
    p = os.path.join(ctx["tmp"], "head_f32.npy")
    if not os.path.isfile(p):
        raw, _ = volume.read_array(head)
        s, _ = volume.normalise(raw, bits=12, source=head)
        np.save(p, np.asarray(s, np.float32))
    return p


def _volumes(ctx):
    """(name, float32 .npy path): the dense volume and the CT head as float32 in [0, 1] (the
    minimal marcher reads one float channel; both paths then read the same texels)."""
    out = [("Marschner-Lobb %d^3" % ctx["ml_n"], ctx["ml_path"])]
    head = head_float32(ctx)
    if head is not None:
        out.append(("CT head (float32)", head))
    return out


def case_default_cost(ctx):
    res = ctx["res"]
    rows = []
    for vol_name, path in _volumes(ctx):
        for view, sensor in (("perspective", PERSPECTIVE), ("orthographic", "ortho")):
            scenes = {k: make_scene(path, ctx["tf_smooth"], dict({"type": "preint", "ert_threshold": 0.0}, **v), res,
                                    sensor=sensor) for k, v in KINDS.items()}
            scenes.update({k: make_scene(path, ctx["tf_smooth"], dict({"type": "preint", "ert_threshold": 0.0}, **v),
                                         res, sensor=sensor, emitters=SUN) for k, v in LIT.items()})
            cases = {"minimal marcher": baseline_frame("default_cost", scenes["default"], medium_of(scenes["default"]))}
            cases.update({k: (lambda sc: lambda: mi.render(sc))(sc) for k, sc in scenes.items()})
            st = interleaved(cases, ctx["reps"])
            base = st["minimal marcher"]["median_s"]
            ratio = {k: st[k]["median_s"] / base for k in scenes}
            row = {"volume": vol_name, "view": view, "pixels": f"{res}x{res}", "timings": st,
                   "over_minimal_marcher": ratio,
                   "default_over_table_even": st["default"]["median_s"] / st["table even"]["median_s"],
                   "ert_on_over_off": st["default, ERT on"]["median_s"] / st["default"]["median_s"]}
            log(f"  default_cost, {vol_name}, {view}: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratio.items()))
            rows.append(row)
    dense = [r for r in rows if r["view"] == "perspective" and r["volume"].startswith("Marschner")]
    checks = {"default <= 3x the minimal marcher (dense, perspective)": all(r["over_minimal_marcher"]["default"] <= 3.0 for r in dense),
              "default <= 2x table/even": all(r["default_over_table_even"] <= 2.0 for r in rows),
              f"ERT on never slower than off (within {ERT_BAND - 1:.0%}, the medians' noise)":
                  all(r["ert_on_over_off"] <= ERT_BAND for r in rows)}
    return {"rows": rows, "ert_threshold": 0.0, "checks": checks, "pass": all(checks.values())}


def rows_default_cost(r):
    L = []
    for row in r.get("rows", []):
        ratio = row["over_minimal_marcher"]
        t = row["timings"]
        L.append(f"| a frame / the minimal marcher's ({row['volume']}, {row['view']}, {row['pixels']}, smooth TF, ERT off; "
                 f"marcher {t['minimal marcher']['median_s'] * 1e3:.0f} ms) | "
                 + ", ".join(f"{k} {v:.2f}x" for k, v in ratio.items())
                 + f"; default / table even {row['default_over_table_even']:.2f}x; ERT on / off {row['ert_on_over_off']:.3f} | "
                 f"default <= 3x (dense, perspective), <= 2x table even, ERT on <= off | "
                 f"{yes(ratio['default'] <= 3.0 and row['default_over_table_even'] <= 2.0)}, ERT {yes(row['ert_on_over_off'] <= ERT_BAND)} |")
    return L


#: this family's cases
CASES = {"default_cost": Case(case_default_cost, rows_default_cost, None)}
