"""Property-based fuzzing of every input a user writes: TF JSON, ParaView presets, NRRD
headers, raw layouts, integrator and medium properties.

Each example is written to files and rendered by `preint render` in its own process under
an address-space limit and a timeout.  Whatever the input: exit 0 with a finite image, or
exit 2 with one line naming the culprit; never a traceback, a crash, a hang, an allocation
we did not bound ("out of memory"), or an output file from a failed run.

`make test` runs a few examples per input kind (PREINT_FUZZ_EXAMPLES, default 6);
`make fuzz` runs many more.
"""
import json
import os
import re
import subprocess
import sys
import tempfile

import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robustness_cases import limited, scene_xml

EXAMPLES = int(os.environ.get("PREINT_FUZZ_EXAMPLES", "6"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 20,
                suppress_health_check=list(HealthCheck))
TIME_LIMIT = 120



def render_files(files, xml, args=()):
    """Write ``files`` ({name: bytes or text}) and the scene, render, check the contract."""
    with tempfile.TemporaryDirectory(prefix="preint-fuzz-") as d:
        for name, content in files.items():
            with open(os.path.join(d, name), "wb" if isinstance(content, bytes) else "w") as f:
                f.write(content)
        with open(os.path.join(d, "scene.xml"), "w") as f:
            f.write(xml)
        out = os.path.join(d, "out.exr")
        r = subprocess.run([sys.executable, "-m", "preint_cli", "render", "scene.xml", "-o", "out.exr", *args],
                           capture_output=True, text=True, timeout=TIME_LIMIT, preexec_fn=limited, cwd=d)
        text = r.stderr + r.stdout
        assert r.returncode in (0, 2), (r.returncode, text[-3000:])
        assert "Traceback" not in text, text[-3000:]
        assert not re.search(r"out of memory|Cannot allocate|MemoryError|bad_alloc", text), text[-3000:]
        if r.returncode == 2:
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("preint: error: "), r.stderr
            assert len(lines[0]) > len("preint: error: ") + 8        # says something
            assert not os.path.exists(out)
        else:
            img = np.array(mi.Bitmap(out))
            assert np.all(np.isfinite(img))
        assert not [p for p in os.listdir(d) if p.startswith(".preint-")]
        return r


# -- value strategies -------------------------------------------------------------
weird_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                         st.sampled_from([0.0, -0.0, 1.0, 0.5, 1e-300, 1e308, -1.0, 1e39, 3.4e38]))
numbers = st.one_of(weird_floats, st.integers(-10 ** 6, 10 ** 6), st.sampled_from([10 ** 40, -(10 ** 40)]))
junk = st.one_of(st.text(max_size=4), st.booleans(), st.none(), st.just({}))
value = st.one_of(numbers, numbers, junk)
unit = st.floats(-0.2, 1.2)


@st.composite
def tf_documents(draw):
    """Mostly plausible TFs with a flaw or two, sometimes anything at all."""
    if draw(st.integers(0, 4)) == 0:
        return draw(st.one_of(value, st.lists(value, max_size=4),
                              st.dictionaries(st.sampled_from(["points", "color", "extinction", "x"]),
                                              st.one_of(value, st.lists(value, max_size=5)), max_size=4)))
    n = draw(st.integers(1, 6))
    points = sorted(draw(st.lists(unit, min_size=n, max_size=n)))
    if draw(st.booleans()):
        points = draw(st.permutations(points))
    doc = {"points": points,
           "color": draw(st.lists(st.lists(unit, min_size=3, max_size=3), min_size=n, max_size=n)),
           "extinction": draw(st.lists(st.one_of(st.floats(0, 100), weird_floats), min_size=n, max_size=n))}
    for key in draw(st.sets(st.sampled_from(list(doc)), max_size=2)):   # break a key or two
        doc[key] = draw(st.one_of(value, st.lists(value, max_size=n + 1)))
    return doc


@st.composite
def presets(draw):
    def quads(width):
        n = draw(st.integers(0, 5))
        flat = []
        for x in sorted(draw(st.lists(st.floats(-1, 2), min_size=n, max_size=n))):
            flat += [x] + draw(st.lists(st.one_of(unit, weird_floats), min_size=width - 1, max_size=width - 1))
        if draw(st.integers(0, 3)) == 0:
            flat = flat[:draw(st.integers(0, max(len(flat), 1)))]       # odd length
        return flat
    p = {"Name": draw(st.text(max_size=5)), "RGBPoints": quads(4)}
    if draw(st.booleans()):
        p["Points"] = quads(4)
    if draw(st.booleans()):
        p["ColorSpace"] = draw(st.sampled_from(["RGB", "Lab", "Diverging", "junk"]))
    if draw(st.integers(0, 5)) == 0:
        p[draw(st.sampled_from(["RGBPoints", "Points"]))] = draw(value)
    return draw(st.sampled_from([[p], p, [p, p], []]))


@st.composite
def nrrd_files(draw):
    fields = {"type": draw(st.sampled_from(["uint8", "int16", "uint16", "float", "double", "int8", "block", "junk"])),
              "dimension": draw(st.sampled_from(["3", "4", "2", "1", "0", "x"])),
              "sizes": " ".join(str(v) for v in draw(st.lists(st.sampled_from([0, 1, 2, 4, 8, 16, -3, 10 ** 6, 10 ** 12]),
                                                              min_size=1, max_size=4))),
              "encoding": draw(st.sampled_from(["raw", "gzip", "ascii", "bzip2", "junk"]))}
    if draw(st.booleans()):
        fields["spacings"] = " ".join(str(draw(weird_floats)) for _ in range(3))
    if draw(st.booleans()):
        fields["endian"] = draw(st.sampled_from(["little", "big", "middle"]))
    drop = draw(st.sets(st.sampled_from(list(fields)), max_size=1))
    header = "NRRD0004\n" + "".join(f"{k}: {v}\n" for k, v in fields.items() if k not in drop) + "\n"
    data = draw(st.binary(max_size=600))
    if fields["encoding"] == "gzip" and draw(st.booleans()):
        import gzip
        data = gzip.compress(data)
    return header.encode() + data


prop_values = {
    "step_size": ("float", st.one_of(weird_floats, st.floats(1e-3, 8))),
    "table_size": ("integer", st.integers(-5, 1 << 25)),
    "ert_threshold": ("float", weird_floats),
    "macro_cell": ("integer", st.integers(-2, 1 << 31)),
    "max_table_mib": ("float", weird_floats),
    "jitter": ("boolean", st.booleans()),
    "empty_space_skipping": ("boolean", st.booleans()),
    "classification": ("string", st.sampled_from(["post", "pre", "preint", "preint_nosa", "preint_1d", "x", ""])),
    "segments": ("string", st.sampled_from(["even", "cells", "cubic", "faces", ""])),
    "shading": ("string", st.sampled_from(["none", "phong", "gouraud"])),
    "specular_power": ("float", weird_floats),
    "iso_values": ("string", st.lists(st.one_of(weird_floats, st.floats(0, 1)), max_size=4).map(lambda v: " ".join(map(str, v)))),
    "iso_opacity": ("float", weird_floats),
    "scattering": ("string", st.sampled_from(["none", "single", "double"])),
    "blend": ("string", st.sampled_from(["composite", "mip", "minip", "average", "max", ""])),
    "clip_planes": ("string", st.lists(st.one_of(weird_floats, st.floats(-2, 2)), max_size=29)
                    .map(lambda v: " ".join(map(str, v)))),
}
medium_values = {
    "extinction_scale": ("float", weird_floats),
    "spacing": ("string", st.lists(st.one_of(weird_floats, st.just("x")), max_size=4).map(lambda v: " ".join(map(str, v)))),
    "range": ("string", st.lists(weird_floats, max_size=3).map(lambda v: " ".join(map(str, v)))),
    "honor_spacing": ("boolean", st.booleans()),
    "max_volume_gib": ("float", weird_floats),
    "opacity_unit_distance": ("float", weird_floats),
    "crop": ("string", st.lists(st.one_of(weird_floats, st.floats(-0.5, 1.5)), max_size=7)
             .map(lambda v: " ".join(map(str, v)))),
    "gradient_opacity": ("string", st.lists(st.one_of(weird_floats, st.floats(-1, 10)), max_size=9)
                         .map(lambda v: " ".join(map(str, v)))),
    "rescale": ("string", st.lists(weird_floats, max_size=3).map(lambda v: " ".join(map(str, v)))),
}


def props_xml(chosen):
    return "".join(f'<{kind} name="{name}" value="{str(v).lower() if kind == "boolean" else v}"/>'
                   for name, (kind, v) in chosen.items())


def draw_props(draw, table, max_size=3):
    names = draw(st.sets(st.sampled_from(sorted(table)), max_size=max_size))
    return {n: (table[n][0], draw(table[n][1])) for n in names}


def volume_bytes():
    import io
    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(1).random((8, 8, 8)).astype(np.float32))
    return buf.getvalue()


TF_OK = json.dumps({"points": [0, 1], "color": [[1, 0.5, 0.2]] * 2, "extinction": [2, 2]})
SMALL = ["-D", "res=8"]


@FUZZ
@given(doc=tf_documents())
def test_fuzz_tf_json(doc):
    render_files({"v.npy": volume_bytes(), "tf.json": json.dumps(doc)}, scene_xml(), SMALL)


@FUZZ
@given(doc=presets(), props=st.data())
def test_fuzz_paraview_presets(doc, props):
    chosen = draw_props(props.draw, {k: medium_values[k] for k in ("opacity_unit_distance",)}, 1)
    extra = props_xml(chosen) + (f'<string name="tf_range" value="{props.draw(st.sampled_from(["0 1", "1 0", "0 0", "nan 1", "-5 5"]))}"/>'
                                 if props.draw(st.booleans()) else "")
    render_files({"v.npy": volume_bytes(), "tf.json": json.dumps(doc)}, scene_xml(medium=extra), SMALL)


@FUZZ
@given(data=nrrd_files())
def test_fuzz_nrrd_headers(data):
    render_files({"v.nrrd": data, "tf.json": TF_OK}, scene_xml(volume="v.nrrd"), SMALL)


@FUZZ
@given(dims=st.lists(st.one_of(st.integers(-2, 40), st.sampled_from([10 ** 9, 2.5]), st.just("x")), max_size=4),
       dtype=st.sampled_from(["uint8", "int16", "uint16", "float32", "float64", "uint64", "x"]),
       order=st.sampled_from(["little", "big", "middle"]), header=st.integers(-10, 64),
       size=st.integers(0, 5000))
def test_fuzz_raw_layouts(dims, dtype, order, header, size):
    raw = bytes(np.random.default_rng(size).integers(0, 255, size, dtype=np.uint8))
    medium = (f'<string name="dimensions" value="{" ".join(map(str, dims))}"/><string name="dtype" value="{dtype}"/>'
              f'<string name="byte_order" value="{order}"/><integer name="header_bytes" value="{header}"/>')
    render_files({"v.raw": raw, "tf.json": TF_OK}, scene_xml(medium=medium, volume="v.raw"), SMALL)


@FUZZ
@given(data=st.data())
def test_fuzz_properties(data):
    integ = draw_props(data.draw, prop_values)
    med = draw_props(data.draw, medium_values)
    render_files({"v.npy": volume_bytes(), "tf.json": TF_OK},
                 scene_xml(medium=props_xml(med), integrator=props_xml(integ)), SMALL)


def test_the_checker_is_not_vacuous(monkeypatch):
    """The contract's checker accepts a good render and rejects what the contract forbids."""
    r = render_files({"v.npy": volume_bytes(), "tf.json": TF_OK}, scene_xml(), SMALL)
    assert r.returncode == 0
    forbidden = [(1, "", "boom"), (2, "", "preint: error: x\nTraceback (most recent call last):"),
                 (2, "", "preint: error: out of memory"), (2, "", "two\nlines"), (-11, "", "")]
    for code, out, err in forbidden:
        monkeypatch.setattr(subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, code, out, err))
        with pytest.raises(AssertionError):
            render_files({"tf.json": TF_OK}, scene_xml(), SMALL)
