"""Bricks against one process on random scenes: volumes (float32, 8- and 12-bit, anisotropic
boxes), TFs with zero bands and opaque peaks, every segment kind and classification, step
sizes, skipping, early termination thresholds, crop, clip planes, gradient opacity, Phong,
jitter, and cameras outside, inside and orthographic, as 2^3 to 4^3 bricks: the bricked
image equals ``mi.render``'s to 1e-5 (the reference is the one-process render of the same
scene, which tests elsewhere hold against exact references).

`make test` runs a few seeds (PREINT_FUZZ_EXAMPLES, default 6: two here); `make fuzz` many.
"""
import json
import os

import mitsuba as mi
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from preint import distributed

TOL = 1e-5
EXAMPLES = max(1, int(os.environ.get("PREINT_FUZZ_EXAMPLES", "6")) // 3)


def random_volume(rng):
    shape = tuple(int(v) for v in rng.integers(12, 40, 3))
    z, y, x = np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij")
    c = rng.random(3)
    v = 0.8 * np.exp(-((x - c[2]) ** 2 + (y - c[1]) ** 2 + (z - c[0]) ** 2) * rng.uniform(3, 12)) \
        + 0.2 * rng.uniform(0, 1) * rng.random(shape)
    v = v / v.max()
    kind = rng.choice(["float32", "uint8", "uint12"])
    if kind == "uint8":
        return np.rint(v * 255).astype(np.uint8), ""
    if kind == "uint12":
        return np.rint(v * 4095).astype(np.uint16), '<integer name="bits" value="12"/>'
    return v.astype(np.float32), ""


def random_scene(rng, folder):
    """(scene path, bricks per axis, what was drawn)."""
    v, medium = random_volume(rng)
    np.save(os.path.join(folder, "v.npy"), v)
    n = int(rng.integers(2, 6))
    points = np.sort(np.concatenate([[0.0, 1.0], rng.random(n - 2)]))
    extinction = rng.uniform(0, 60, n) * (rng.random(n) > 0.3)
    with open(os.path.join(folder, "tf.json"), "w") as f:
        json.dump({"points": points.tolist(), "color": rng.random((n, 3)).tolist(),
                   "extinction": extinction.tolist()}, f)
    segments = str(rng.choice(["even", "cells", "cubic"]))
    integ = (f'<string name="segments" value="{segments}"/><string name="classification" '
             f'value="{rng.choice(["preint", "post", "preint_1d", "preint_nosa", "pre"])}"/>'
             f'<float name="step_size" value="{rng.choice([0.5, 1.0, 1.7])}"/>')
    if rng.random() < 0.5:
        integ += f'<boolean name="empty_space_skipping" value="{str(rng.random() < 0.5).lower()}"/>'
    if rng.random() < 0.3:
        integ += f'<float name="ert_threshold" value="{rng.choice([1e-2, 1e-3, 0.05])}"/>'
    if rng.random() < 0.2:
        nrm = rng.normal(size=3)
        integ += f'<string name="clip_planes" value="{nrm[0]} {nrm[1]} {nrm[2]} {rng.uniform(-0.3, 0.3)}"/>'
    if rng.random() < 0.2 and segments != "cubic":
        integ += '<string name="shading" value="phong"/>'
    if rng.random() < 0.15 and segments == "even":
        integ += '<boolean name="jitter" value="true"/>'
    if rng.random() < 0.2:
        lo, hi = rng.uniform(0, 0.3, 3), rng.uniform(0.7, 1, 3)
        medium += f'<string name="crop" value="{" ".join(map(str, [*lo, *hi]))}"/>'
    if rng.random() < 0.2:
        medium += '<string name="gradient_opacity" value="0 0.2 0.5 1"/>'
    size = rng.uniform(0.5, 1.5, 3) if rng.random() < 0.3 else np.ones(3)
    if not np.all(size == 1):
        medium += f'<transform name="to_world"><scale x="{size[0]}" y="{size[1]}" z="{size[2]}"/></transform>'
    inside = rng.random() < 0.3
    ortho = not inside and rng.random() < 0.2
    if inside:
        origin = rng.uniform(0.2, 0.8, 3)
    else:
        d = rng.normal(size=3)
        origin = 0.5 + d / np.linalg.norm(d) * rng.uniform(1.3, 2.5)
    target = (0.5 + rng.uniform(-0.2, 0.2, 3)) * size
    origin = origin * size
    lens = f'<float name="fov" value="{rng.uniform(30, 80)}"/>' if not ortho else ""
    zoom = f'<scale value="{0.8 * size.max()}"/>' if ortho else ""
    half = size / 2
    xml = f"""<scene version="3.0.0"><integrator type="preint">{integ}</integrator>
<sensor type="{'orthographic' if ortho else 'perspective'}">{lens}<transform name="to_world">{zoom}
<lookat origin="{origin[0]}, {origin[1]}, {origin[2]}" target="{target[0]}, {target[1]}, {target[2]}" up="0, 1, 0"/>
</transform><sampler type="independent"><integer name="sample_count" value="{rng.choice([1, 2])}"/></sampler>
<film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="32"/>
<string name="pixel_format" value="rgba"/></film></sensor>
<emitter type="constant"><rgb name="radiance" value="0.2, 0.3, 0.4"/></emitter>
<shape type="cube"><transform name="to_world"><scale x="{half[0]}" y="{half[1]}" z="{half[2]}"/>
<translate x="{half[0]}" y="{half[1]}" z="{half[2]}"/></transform><bsdf type="null"/>
<medium type="tfmedium" name="interior"><string name="filename" value="{os.path.join(folder, 'v.npy')}"/>
<string name="transfer_function" value="{os.path.join(folder, 'tf.json')}"/>{medium}</medium></shape></scene>"""
    path = os.path.join(folder, "s.xml")
    with open(path, "w") as f:
        f.write(xml)
    count = int(rng.integers(2, min(4, min(v.shape) // 4) + 1))       # bricks of >= 4 voxels an axis
    return path, count, f"{v.dtype}{v.shape} {segments} inside={inside} ortho={ortho} count={count}\n{xml}"


@settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 20, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_fuzz_bricks_equal_one_process(tmp_path_factory, seed):
    folder = str(tmp_path_factory.mktemp("bricks"))
    path, count, drawn = random_scene(np.random.default_rng(seed), folder)
    ref = np.asarray(mi.render(mi.load_file(path)))
    img = np.asarray(distributed.render_bricks(path, count))
    err = float(np.abs(img - ref).max())
    assert err <= TOL, (err, drawn)
