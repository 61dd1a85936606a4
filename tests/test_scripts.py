"""The validation script on a tiny configuration: its references agree, its table is whole."""
import json
import os
import subprocess
import sys

from conftest import ROOT


def test_validate_script_small(tmp_path):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "validate.py"), "--res", "12", "--spp", "256",
                        "--steps", "1", "0.25", "--scenes", "marschner_lobb", "--out", str(tmp_path), "--no-light"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "[marschner_lobb] preint" in r.stdout          # progress is shown
    with open(tmp_path / "validation" / "validation.json") as f:
        rep = json.load(f)["scenes"]["marschner_lobb"]
    # the references agree within (a few times) their own noise
    assert rep["fine_vs_dtemission"] < 3 * rep["noise_dtemission"] + 1e-3
    assert rep["fine_T_vs_volpath"] < 3 * rep["noise_volpath"] + 1e-3
    rows = {(x["mode"], x["step"]): x for x in rep["rows"]}
    assert len(rows) == 10
    # finer steps are closer to the fine-step reference, for every mode
    for mode in ("post", "pre", "preint", "preint_nosa", "preint_1d"):
        assert rows[(mode, 0.25)]["vs_fine"]["rel_rmse"] < rows[(mode, 1.0)]["vs_fine"]["rel_rmse"]
    md = (tmp_path / "validation.md").read_text()
    assert md.count("| preint |") == 2 and "references agree" in md


def test_fit_tf_script_small(tmp_path):
    """fit_tf on a tiny configuration: the held-out view, which the fit never sees, gets
    closer to the hidden TF's image (by PSNR) as the TF is fitted to the other views."""
    from conftest import shared_file
    shared_file("headsq.nrrd")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "fit_tf.py"), "--iters", "40",
                        "--compare-iters", "2", "--res", "32", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    with open(tmp_path / "fit.json") as f:
        p1 = json.load(f)["part1"]
    assert p1["held_out_psnr_final"] > p1["held_out_psnr_start"] + 5.0, p1["held_out_psnr_final"]
    assert set(json.load(open(tmp_path / "fit.json"))["part2"]) == {"skin_bone", "peaks"}


def test_fit_tf_refuses_bad_arguments(tmp_path):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "fit_tf.py"), "--iters", "0",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.strip() == "fit_tf: --iters must be in [1, 100000], got 0"
    assert not os.listdir(tmp_path)


def test_figure_scripts_refuse_a_missing_input(tmp_path):
    """Without the CT volume a figure script writes nothing: exit 2, one line naming the file
    (it used to overwrite the committed figure with empty panels)."""
    env = dict(os.environ, PREINT_SHARED_DATA=str(tmp_path / "nothing"))
    for name in ("fig_lighting", "fig_presets", "fig_slides"):
        figure = os.path.join(ROOT, "results", name, "figure.png")
        before = os.stat(figure).st_mtime_ns if os.path.exists(figure) else None
        r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", f"{name}.py")], capture_output=True,
                           text=True, timeout=600, env=env)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, (name, r.stderr[-2000:])
        assert f"needs {tmp_path / 'nothing' / 'headsq.nrrd'}" in lines[0]
        assert (os.stat(figure).st_mtime_ns if os.path.exists(figure) else None) == before


def test_bench_writes_results_only_when_asked(tmp_path):
    """Without --write the bench leaves results/ and the README alone."""
    readme = os.path.join(ROOT, "README.md")
    before = open(readme).read()
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench.py"), "--only", "against_base"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pass --write to update results/bench" in r.stdout and open(readme).read() == before
    r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench.py"), "--quick", "--write"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "--write: a --quick run's numbers are not the results" in r.stderr
