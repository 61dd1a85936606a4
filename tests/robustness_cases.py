"""Bad and extreme inputs to `preint render`, each with the exit status and the one line it
must give.  Shared by tests/test_robustness.py (every case a test) and
scripts/robustness.py (which writes results/robustness.md with the messages)."""
import json
import os
import resource
import zlib

import numpy as np

#: Address space of each run (RLIMIT_AS): a case that allocates without bound fails.
MEMORY_LIMIT = 4 << 30


def limited():
    """preexec_fn of every case's process: the memory limit."""
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))

TF_OK = {"points": [0, 1], "color": [[1, 0.5, 0.2]] * 2, "extinction": [2, 2]}


def scene_xml(medium="", integrator="", sampler='<integer name="sample_count" value="$spp"/>',
              shape="cube", bsdf='<bsdf type="null"/>', emitter='<rgb name="radiance" value="0.5"/>',
              volume="v.npy", tf="tf.json", transform='<scale value="0.5"/><translate value="0.5, 0.5, 0.5"/>'):
    """A 16^3 volume, 32^2 image scene with $-defaults for the values the cases vary."""
    return f"""<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="32"/>
    <default name="step" value="1"/>
    <default name="mode" value="preint"/>
    <integrator type="preint">
        <string name="classification" value="$mode"/>
        <float name="step_size" value="$step"/>
        {integrator}
    </integrator>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0" up="0, 1, 0"/></transform>
        <sampler type="independent">{sampler}</sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/></film>
    </sensor>
    <emitter type="constant">{emitter}</emitter>
    <medium type="tfmedium" id="volume">
        <string name="filename" value="{volume}"/>
        <string name="transfer_function" value="{tf}"/>
        {medium}
    </medium>
    <shape type="{shape}">
        <transform name="to_world">{transform}</transform>
        {bsdf}
        <ref name="interior" id="volume"/>
    </shape>
</scene>
"""


def _write(folder, name, content):
    path = os.path.join(folder, name)
    mode = "wb" if isinstance(content, bytes) else "w"
    with open(path, mode) as f:
        f.write(content)
    return path


def gzip_nrrd_of_zeros(path, n=1024):
    """A ~1 MiB gzip NRRD whose header says n^3 uint8 voxels (zeros), written in chunks."""
    header = f"NRRD0004\ntype: uint8\ndimension: 3\nsizes: {n} {n} {n}\nencoding: gzip\n\n".encode()
    comp = zlib.compressobj(9, zlib.DEFLATED, 31)            # 31: gzip container
    chunk = bytes(1 << 24)
    with open(path, "wb") as f:
        f.write(header)
        for _ in range(n ** 3 // len(chunk)):
            f.write(comp.compress(chunk))
        f.write(comp.flush())
    return path


def sparse_npy(path, shape=(2048, 2048, 1024)):
    """A 16 GiB float32 .npy that takes no disk: its header, then a hole."""
    header = {"descr": "<f4", "fortran_order": False, "shape": shape}
    h = repr(header).encode()
    pad = 64 - (10 + len(h) + 1) % 64
    with open(path, "wb") as f:
        f.write(b"\x93NUMPY\x01\x00" + (len(h) + pad + 1).to_bytes(2, "little") + h + b" " * pad + b"\n")
        f.truncate(f.tell() + int(np.prod(shape)) * 4)
    return path


def setup(folder):
    """Write the files every case reads; returns nothing, the cases name them."""
    rng = np.random.default_rng(0)
    np.save(os.path.join(folder, "v.npy"), rng.random((16, 16, 16)).astype(np.float32))
    np.save(os.path.join(folder, "v16.npy"), (rng.random((16, 16, 16)) * 4000).astype(np.uint16))
    (rng.random(16 ** 3) * 255).astype(np.uint8).tofile(os.path.join(folder, "v.raw"))
    _write(folder, "tf.json", json.dumps(TF_OK))
    _write(folder, "scene.xml", scene_xml())
    tfs = {
        "huge_ext.json": dict(TF_OK, extinction=[1e308, 1e308]),
        "f32_ext.json": dict(TF_OK, extinction=[1e39, 1e39]),
        "strings.json": dict(TF_OK, extinction=["2", "2"]),
        "bools.json": dict(TF_OK, extinction=[True, True]),
    }
    for name, d in tfs.items():
        _write(folder, name, json.dumps(d))
    _write(folder, "digits.json", '{"points": [0, 1], "color": [[1, 1, 1], [1, 1, 1]], "extinction": [1, '
           + "9" * 5000 + "]}")
    _write(folder, "nested.json", "[" * 100000 + "]" * 100000)
    preset = lambda **kw: [dict({"Name": "p", "RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1],
                                 "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}, **kw)]
    _write(folder, "odd_rgb.json", json.dumps(preset(RGBPoints=[0, 1, 1, 1, 1, 1, 1])))
    _write(folder, "rgb_text.json", json.dumps(preset(RGBPoints="0 1 1 1")))
    _write(folder, "albedo_ok.json", json.dumps({"points": [0, 1], "color": [[1, 1, 1]] * 2, "extinction": [0, 4],
                                                "albedo": [0.5, 0.5]}))
    _write(folder, "albedo.json", json.dumps({"points": [0, 1], "color": [[1, 1, 1]] * 2, "extinction": [0, 4],
                                             "albedo": [0, 2]}))
    _write(folder, "midpoint.json", json.dumps(preset(Points=[0, 0, 1.5, 0, 1, 1, 0.5, 0])))
    _write(folder, "sharpness.json", json.dumps(preset(Points=[0, 0, 0.5, -0.2, 1, 1, 0.5, 0])))
    comb = {"points": [0, 0.3, 0.31, 0.32, 1], "color": [[1, 1, 1]] * 5, "extinction": [0, 0, 50, 0, 0]}
    _write(folder, "comb.json", json.dumps(comb))
    for name, extra in {
        "sphere.xml": dict(shape="sphere", transform='<scale value="0.5"/><translate value="0.5, 0.5, 0.5"/>'),
        "diffuse.xml": dict(bsdf='<bsdf type="diffuse"/>'),
        "fixed_spp.xml": dict(sampler='<integer name="sample_count" value="0"/>'),
        "nan_scale.xml": dict(transform='<scale value="nan"/><translate value="0.5, 0.5, 0.5"/>'),
        "inf_env.xml": dict(emitter='<rgb name="radiance" value="1e39"/>'),
    }.items():
        _write(folder, name, scene_xml(**extra))
    gzip_nrrd_of_zeros(os.path.join(folder, "zeros1024.nrrd"))
    sparse_npy(os.path.join(folder, "sparse16g.npy"))


def medium_scene(name, medium="", **kw):
    """(file name, XML) of a scene with extra medium properties."""
    return name, scene_xml(medium=medium, **kw)


#: (id, what the issue saw, scene file or (name, xml), CLI arguments, exit status, message regex)
CASES = [
    ("spp-0-xml", "SIGFPE, exit 136", "scene.xml", ["-D", "spp=0"], 2, r"sample_count: the sampler takes 0 samples"),
    ("spp-0-fixed", "SIGFPE", "fixed_spp.xml", [], 2, r"sample_count: the sampler takes 0 samples"),
    ("step-1e-9", "hang (> 2^32 segments)", "scene.xml", ["-D", "step=1e-9"], 2, r"step_size: must lie in \[0.00390625"),
    ("step-1e-38-1d", "hang", "scene.xml", ["-D", "step=1e-38", "-D", "mode=preint_1d"], 2, r"step_size: must lie in"),
    ("step-1e-4", "red 1.005 (float32 drift)", "scene.xml", ["-D", "step=1e-4"], 2, r"step_size: must lie in"),
    ("step-inf", "NaN image, exit 0", "scene.xml", ["-D", "step=inf"], 2, r"step_size: must be a finite number"),
    ("gzip-1024-zeros", "9 GiB peak", medium_scene("z.xml", '<float name="max_volume_gib" value="3"/>',
                                                   volume="zeros1024.nrrd"), [], 2,
     r"filename: .*zeros1024.nrrd holds 1024 x 1024 x 1024 voxels, which need about 4 GiB .* max_volume_gib = 3"),
    ("sparse-16g-npy", "20.6 GB RSS, empty Traceback", medium_scene("s.xml", volume="sparse16g.npy"), [], 2,
     r"filename: .*sparse16g.npy holds 1024 x 2048 x 2048 voxels, which need about 24 GiB"),
    ("budget-small", "(a budget refuses what exceeds it)", medium_scene("b.xml", '<float name="max_volume_gib" value="1e-5"/>'),
     [], 2, r"filename: .*v.npy holds 16 x 16 x 16 voxels, which need about 2.29e-05 GiB .* max_volume_gib = 1e-05"),
    ("budget-pre", "(pre's classified volume: 16 bytes a voxel more)", medium_scene("bp.xml", '<float name="max_volume_gib" value="6e-5"/>'),
     ["-D", "mode=pre"], 2, r"classification pre: 16 bytes a voxel more for the 16 x 16 x 16 volume need about 8.39e-05 GiB.* max_volume_gib = 6e-05"),
    ("budget-gradient", "(the lighting's gradient texture)", medium_scene("bg.xml", '<float name="max_volume_gib" value="6e-5"/>',
                                                                           integrator='<string name="iso_values" value="0.5"/>'),
     [], 2, r"shading: 16 bytes a voxel more for the 16 x 16 x 16 volume"),
    ("scatter-env-only", "(only delta emitters scatter: said once)", medium_scene("se.xml", tf="albedo_ok.json",
                                                                                  integrator='<string name="scattering" value="single"/>'),
     [], 0, r"scattering: the scene has no delta emitter"),
    ("phong-env-only", "(darkened without a word)", medium_scene("pe.xml", integrator='<string name="shading" value="phong"/>'),
     [], 0, r"shading 'phong': the volume is lit by the scene's delta emitters .* has none \(it has: "
            r"ConstantBackgroundEmitter\): only the ambient term shades it"),
    ("iso-env-only", "(isosurfaces unlit without a word)", medium_scene("ie.xml", integrator='<string name="iso_values" value="0.5"/>'),
     [], 0, r"iso_values: the volume is lit by the scene's delta emitters"),
    ("area-light-lit", "(an area light ignored without a word)",
     medium_scene("al2.xml", integrator='<string name="shading" value="phong"/>',
                  emitter='<rgb name="radiance" value="0.5"/></emitter><shape type="rectangle"><transform name="to_world">'
                          '<translate value="0.5, 0.5, 4"/></transform><emitter type="area"><rgb name="radiance" value="1"/>'
                          '</emitter></shape><emitter type="directional"><vector name="direction" value="0, 0, -1"/>'),
     [], 0, r"shading 'phong': an area light does not light the volume"),
    ("cuda-without-gpu", "Dr.Jit's raw 'CUDA backend hasn't been initialized'", "scene.xml", ["--variant", "cuda_ad_rgb"],
     2, r"--variant: 'cuda_ad_rgb' needs a CUDA GPU and its driver"),
    ("spectral-variant", "(not supported, said late)", "scene.xml", ["--variant", "llvm_ad_spectral"],
     2, r"--variant: 'llvm_ad_spectral' is not supported"),
    ("negative-radiance", "negative pixels, exit 0", medium_scene("nr.xml", emitter='<rgb name="radiance" value="-1"/>'),
     [], 2, r": radiance.value must be finite and >= 0 \(light is not negative\), got -1"),
    ("scatter-no-albedo", "(a TF without albedo scatters nothing: said)", medium_scene("sa.xml", integrator='<string name="scattering" value="single"/>'),
     [], 0, r"scattering: the TF's albedo is zero everywhere"),
    ("phase-unknown", "(a nested phase of an unknown type)", medium_scene("ph.xml", '<phase type="nope"/>'),
     [], 2, r"nope"),
    ("albedo-2", "(albedo outside [0, 1])", medium_scene("al.xml", tf="albedo.json"), [], 2,
     r"albedo.json: 'albedo' must lie in \[0, 1\], found \[0, 2\]"),
    ("macro-cell-1e7", "6 GiB on a 16^3 volume", medium_scene("m.xml", integrator='<integer name="macro_cell" value="10000000"/>'),
     [], 2, r"macro_cell: must be <= 32768 voxels, got 10000000"),
    ("macro-cell-1e4", "(a cell larger than the volume is the volume)", medium_scene("m4.xml", integrator='<integer name="macro_cell" value="10000"/>'),
     [], 0, r"(?m)^preint: wrote"),
    ("table-16M-1d", "3.1 GB peak", "scene.xml", ["-D", "mode=preint_1d"], None, None),   # replaced below
    ("range-float-max", "numpy overflow warning on stderr", medium_scene("rmax.xml", '<string name="range" value="0 3.4028235677973366e+38"/>'),
     [], 0, r"(?m)^preint: wrote"),
    ("range-inf", "NaN image", medium_scene("r.xml", '<string name="range" value="-inf inf"/>'), [], 2,
     r"range: expected 2 finite numbers, got '-inf inf'"),
    ("extinction-1e308", "NaN image", medium_scene("e.xml", tf="huge_ext.json"), [], 2,
     r"transfer_function .*huge_ext.json: the largest extinction 1e\+308 is an optical depth"),
    ("extinction-1e39-nosa", "NaN image", medium_scene("e39.xml", tf="f32_ext.json"), ["-D", "mode=preint_nosa"], 2,
     r"transfer_function .*f32_ext.json: the largest extinction 1e\+39 is an optical depth"),
    ("spacing-nan", "background only / empty error", medium_scene("sn.xml", '<string name="spacing" value="nan 1 1"/>'),
     [], 2, r"spacing: expected 3 finite numbers, got 'nan 1 1'"),
    ("to-world-nan-cube", "empty '(see above)'", "nan_scale.xml", [], 2,
     r"the cube holding the tfmedium has a NaN or infinite to_world"),
    ("to-world-nan-medium", "background only", medium_scene("tw.xml", '<transform name="to_world"><scale value="nan"/></transform>'),
     [], 2, r"to_world: the transform has NaN or infinite entries"),
    ("digits-5000", "bare Traceback", medium_scene("d.xml", tf="digits.json"), [], 2,
     r"transfer_function: malformed JSON in .*digits.json.*digit"),
    ("nesting-1e5", "bare Traceback", medium_scene("n.xml", tf="nested.json"), [], 2,
     r"transfer_function: .*nested.json is nested too deeply"),
    ("rgbpoints-odd", "bare Traceback", medium_scene("o.xml", tf="odd_rgb.json"), [], 2,
     r"odd_rgb.json: 'RGBPoints' must be a flat list of 4-tuples \(got 7 numbers\)"),
    ("rgbpoints-text", "bare Traceback", medium_scene("t.xml", tf="rgb_text.json"), [], 2,
     r"rgb_text.json: 'RGBPoints' must be a flat list of 4-tuples, got str"),
    ("header-bytes-neg", "bare Traceback", medium_scene("h.xml", '<string name="dimensions" value="16 16 16"/>'
                                                       '<integer name="header_bytes" value="-8"/>', volume="v.raw"),
     [], 2, r"header_bytes: must be >= 0, got -8"),
    ("dimensions-inf", "bare Traceback", medium_scene("di.xml", '<string name="dimensions" value="inf 1 1"/>', volume="v.raw"),
     [], 2, r"dimensions: expected 3 finite whole numbers, got 'inf 1 1'"),
    ("dimensions-frac", "truncated silently", medium_scene("df.xml", '<string name="dimensions" value="16.5 16 32"/>', volume="v.raw"),
     [], 2, r"dimensions: expected 3 whole numbers, got '16.5 16 32'"),
    ("max-table-mib-nan", "bare Traceback", medium_scene("mt.xml", integrator='<float name="max_table_mib" value="nan"/>'),
     [], 2, r"max_table_mib: must be a finite number, got nan"),
    ("spp-1e7", "'drjit.custom(...) (see above)'", "scene.xml", ["--spp", "10000000"], 2, r"--spp: samples per pixel must lie in \[1, 1048576\], got 10000000"),
    ("res-0", "'(see above)'", "scene.xml", ["-D", "res=0"], 2, r"film: 0 x 0 pixels"),
    ("res-1e5", "'(see above)'", "scene.xml", ["-D", "res=100000"], 2, r"film: 100000 x 100000 = 10000000000 pixels, over 16777216"),
    ("unknown-property", "only 'Found 1 unreferenced property ...:'", medium_scene("u.xml", integrator='<float name="shade" value="1"/>'),
     [], 2, r"unreferenced property in integrator plugin of type \"preint\": float \"shade\": 1"),
    ("unused-define", "only the first line", "scene.xml", ["-D", "bogus=1"], 2, r"Found unused parameters: \$bogus=1"),
    ("extinction-scale-inf", "blamed the TF file", medium_scene("es.xml", '<float name="extinction_scale" value="inf"/>'),
     [], 2, r"extinction_scale: must be a finite number, got inf"),
    ("spacing-1e-300", "blamed the cube's to_world", medium_scene("s3.xml", '<string name="spacing" value="1e-300 1 1"/>'),
     [], 2, r"spacing: must lie in \(1e-30, 1e\+30\], got 1e-300"),
    ("midpoint-1.5", "accepted silently", medium_scene("mp.xml", tf="midpoint.json"), [], 2,
     r"midpoint.json: 'Points' midpoint must lie in \[0, 1\] \(node 0: 1.5\)"),
    ("sharpness-neg", "accepted silently", medium_scene("sh.xml", tf="sharpness.json"), [], 2,
     r"sharpness.json: 'Points' sharpness must lie in \[0, 1\] \(node 0: -0.2\)"),
    ("bits-0", "accepted silently", medium_scene("b0.xml", '<integer name="bits" value="0"/>', volume="v16.npy"), [], 2,
     r"bits: must lie in \[1, 32\], got 0"),
    ("bits-on-float", "accepted silently", medium_scene("bf.xml", '<integer name="bits" value="12"/>'), [], 2,
     r"bits: applies to integer voxels, but .*v.npy holds float32"),
    ("tf-strings", "accepted silently", medium_scene("ts.xml", tf="strings.json"), [], 2,
     r"strings.json: 'extinction' must hold numbers, found \"2\""),
    ("tf-booleans", "accepted silently", medium_scene("tb.xml", tf="bools.json"), [], 2,
     r"bools.json: 'extinction' must hold numbers, found true"),
    ("sphere-holds-medium", "accepted silently", "sphere.xml", [], 2, r"the tfmedium is held by a sphere; it must be the interior medium of a cube"),
    ("diffuse-bsdf", "accepted silently", "diffuse.xml", [], 2, r"the cube holding the tfmedium needs a null BSDF"),
    ("table-2-comb", "black image, no word", medium_scene("tc.xml", tf="comb.json", integrator='<integer name="table_size" value="4"/>'),
     [], 0, r"table_size: 4 entries under-resolve the TF .*table_size 512 resolves"),
    ("inf-environment", "(an image with inf pixels; then the generic NaN guard, naming no emitter)", "inf_env.xml", [], 2,
     r"ConstantBackgroundEmitter: radiance.value must be finite and >= 0 \(light is not negative\), got inf"),
    ("camera-degenerate", "(from Python: NaN rays read the grid out of bounds, a crash)",
     ("cam.xml", scene_xml().replace('up="0, 1, 0"', 'up="0, 0, 1"')), [], 2,
     r"cam.xml \(line \d+, col \d+\): invalid lookat transformation"),
]


def _has_cuda():
    import drjit as dr
    return dr.has_backend(dr.JitBackend.CUDA)


if _has_cuda():      # the case is a machine without a GPU (CI's): there the variant works
    CASES = [c for c in CASES if c[0] != "cuda-without-gpu"]
CASES[[c[0] for c in CASES].index("table-16M-1d")] = (
    "table-16M-1d", "3.1 GB peak", medium_scene("t16.xml", integrator='<integer name="table_size" value="16777216"/>'),
    ["-D", "mode=preint_1d"], 2, r"table_size: must be <= 65536, got 16777216")


def scene_path(folder, scene):
    """The case's scene file, written if the case brings its own XML."""
    if isinstance(scene, tuple):
        return _write(folder, scene[0], scene[1])
    return os.path.join(folder, scene)
