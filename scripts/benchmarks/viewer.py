"""What the viewer's frames cost (issue 37): a drag over the default view of a 256^3 volume
(and the CT head)
as the page's renderer thread sees it (``Session.update`` of the camera, then a preview, its
time as the status line reports it), and the final frame once input stops.  The preview
film is the one the session picks from the times it measured, as in the page."""
import os
import statistics
import time

from preint.viewer.session import Session
from preint.viewer.session import encode
from preint import volume_scene

from .common import SHARED, Case, log, yes

#: the issue's target for a preview (median over a drag, as the status line reports)
PREVIEW_TARGET_S = 0.150
#: a drag: this many inputs, this many degrees apart (a fast drag moves 2-5 degrees an input)
DRAG_STEPS, DRAG_DEGREES = 40, 3.0


def _drag(session, steps):
    """(status-line seconds, input-to-frame seconds, encode seconds, film side) per preview."""
    out = []
    for k in range(steps):
        t0 = time.perf_counter()
        session.update(azimuth=DRAG_DEGREES * (k + 1), elevation=0.5 * k)
        frame = session.render_preview()
        t1 = time.perf_counter()
        encode(frame.image)
        out.append((frame.seconds, t1 - t0, time.perf_counter() - t1, max(frame.image.shape[:2])))
    return out


def _volumes(ctx):
    """(name, path): Marschner-Lobb at the bench's largest size, and the CT head (headsq.nrrd,
    64x64x93 16-bit, as a user opens it) where ../shared has it."""
    out = [(f"Marschner-Lobb {ctx['ml_n']}^3", ctx["ml_path"])]
    head = os.path.join(SHARED, "headsq.nrrd")
    if os.path.isfile(head):
        out.append(("CT head 64x64x93", head))
    return out


def case_view(ctx):
    rows = []
    for (name, path), shading in ((v, sh) for v in _volumes(ctx) for sh in (None, "phong")):
        session = Session(volume_scene.options(path, shading=shading))
        try:
            session.render_preview()          # the first frame compiles the preview kernels
            session.render_final()            # ... and the final frame's
            drag = _drag(session, DRAG_STEPS)
            settled = drag[DRAG_STEPS // 4:]  # after the film size has adapted
            finals = [session.render_final().seconds for _ in range(max(2, ctx["reps"] // 2))]
            w, h = session.size()
            row = {"volume": name, "shading": shading or "none", "size": f"{w}x{h}",
                   "preview_median_s": statistics.median(d[0] for d in drag),
                   "preview_settled_median_s": statistics.median(d[0] for d in settled),
                   "input_to_frame_median_s": statistics.median(d[1] for d in drag),
                   "encode_median_s": statistics.median(d[2] for d in drag),
                   "preview_sides": [d[3] for d in drag],
                   "final_median_s": statistics.median(finals), "finals_s": finals}
        finally:
            session.close()
        log(f"  view, {row['volume']}, shading {row['shading']}: preview {row['preview_median_s'] * 1e3:.0f} ms "
            f"(film side {statistics.median(row['preview_sides']):.0f}), final {row['final_median_s'] * 1e3:.0f} ms")
        rows.append(row)
    ok = all(r["preview_median_s"] <= PREVIEW_TARGET_S for r in rows)
    return {"rows": rows, "drag_steps": DRAG_STEPS, "target_s": PREVIEW_TARGET_S,
            "checks": {"preview median <= 150 ms over a drag": ok}, "pass": ok}


def rows_view(r):
    L = []
    for row in r.get("rows", []):
        sides = sorted(row["preview_sides"])
        L.append(f"| viewer: a drag of {r['drag_steps']} inputs over the default view ({row['volume']}, shading "
                 f"{row['shading']}, view {row['size']}) | preview median {row['preview_median_s'] * 1e3:.0f} ms "
                 f"(films {sides[0]}-{sides[-1]} px a side; input to frame {row['input_to_frame_median_s'] * 1e3:.0f} ms, "
                 f"JPEG {row['encode_median_s'] * 1e3:.0f} ms); final {row['final_median_s'] * 1e3:.0f} ms | "
                 f"preview <= 150 ms | {yes(row['preview_median_s'] <= PREVIEW_TARGET_S)} |")
    return L


#: this family's cases
CASES = {"view": Case(case_view, rows_view, None)}
