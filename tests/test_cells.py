"""Cell-aligned segments (``segments="cells"``): segment ends at the dual grid's faces.

A volume whose s varies along z only, with random values at the voxel centres: along a
ray parallel to z, s is linear between voxel centres and kinks at each.  Segments that end
at the centres see s exactly linear, so the full 2-D table (one entry per segment, the TF's
control points on table entries) gives the exact integral -- a 1-D quadrature of the model,
not the renderer's code -- where even spacing from the box face straddles every kink."""
import numpy as np
import pytest

from helpers import (MODES, medium_of, ortho_z, perspective, preint_integrator, reference_image, rel_rmse, render,
                     scene, write_tf)
from preint import synthetic
from preint.tf import TransferFunction

N, BG, TABLE = 16, 0.25, 256
# control points on table entries j / 255, so the 256-entry TF is the TF itself
PTS = [0.0, 51 / 255, 102 / 255, 153 / 255, 204 / 255, 1.0]
COL = [[0, 0, 0], [1, 0.2, 0.1], [0.2, 0.4, 1], [1, 0.9, 0.2], [0.3, 1, 0.4], [1, 1, 1]]
KAP = [0, 18, 2, 25, 6, 12]


def profile():
    # voxel values on table entries too: the lookups land on entries, not between them
    return np.random.default_rng(7).integers(0, 256, N) / 255.0


def quadrature(tf, values, m=400000):
    """I along a ray down -z through a volume whose s is linear between voxel centres."""
    lam = (np.arange(m) + 0.5) / m
    s = np.interp(1.0 - lam, (np.arange(N) + 0.5) / N, values)        # clamped at the border
    kappa, c = tf(s)
    tau = np.cumsum(kappa) / m
    T_before = np.exp(-(tau - kappa / m))
    return (T_before[:, None] * c * (1 - np.exp(-kappa / m))[:, None]).sum(0) + np.exp(-tau[-1]) * BG


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("cells")
    values = profile()
    np.save(d / "z.npy", np.broadcast_to(values.astype(np.float32)[:, None, None], (N, N, N)).copy())
    tf = write_tf(d / "tf.json", PTS, COL, KAP)
    return d / "z.npy", tf, quadrature(TransferFunction(PTS, COL, KAP), values)


def pixel(setup, segments, step=1.0, mode="preint", table=TABLE):
    vol, tf, _ = setup
    sc = scene(vol, tf, preint_integrator(mode, step, table_size=table, segments=segments, ert_threshold=0.0,
                                          empty_space_skipping=False), sensor=ortho_z(4), bg=BG)
    img = render(sc)
    assert np.ptp(img, axis=(0, 1)).max() < 1e-5          # every ray sees the same profile
    return img[0, 0]


def test_cell_aligned_full_table_is_exact_on_a_piecewise_linear_profile(setup):
    exact = setup[2]
    cells = pixel(setup, "cells")
    even = pixel(setup, "even")
    assert np.abs(exact - BG).max() > 0.05                   # the volume shows
    assert np.abs(cells - exact).max() < 2e-5, (cells, exact)
    assert np.abs(even - exact).max() > 50 * np.abs(cells - exact).max(), (even, cells, exact)


def test_cells_split_long_cells_into_equal_pieces(setup):
    """step 0.25: four pieces a cell, each still on the linear stretch: exact as well."""
    exact = setup[2]
    assert np.abs(pixel(setup, "cells", step=0.25) - exact).max() < 5e-5


@pytest.fixture(scope="module")
def ml(tmp_path_factory):
    d = tmp_path_factory.mktemp("ml_cells")
    np.save(d / "ml.npy", synthetic.marschner_lobb(24))
    tf = write_tf(d / "tf.json", [0, 0.3, 0.45, 0.6, 0.8, 1.0],
                  [[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]],
                  [0, 2, 8, 3, 12, 12])
    sparse = write_tf(d / "sparse.json", [0, 0.55, 0.6, 0.8, 1.0], [[0, 0, 0], [0, 0, 0], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1]],
                      [0, 0, 8, 3, 12])
    return d / "ml.npy", tf, sparse


def ml_scene(ml, mode, step, segments, tf=1, **kw):
    return scene(ml[0], ml[tf], preint_integrator(mode, step, segments=segments, ert_threshold=0.0, **kw),
                 sensor=perspective(12), bg=0.3)


@pytest.fixture(scope="module")
def ml_reference(ml):
    return reference_image(ml_scene(ml, "post", 1.0, "even"), 1 / 64)[0]


@pytest.mark.parametrize("mode", [m for m in MODES if m != "pre"])
def test_cells_converge_to_the_fine_step_reference(ml, ml_reference, mode):
    steps = (0.5, 0.125, 0.03125) if mode == "preint_nosa" else (2.0, 0.5, 0.125)
    err = [rel_rmse(render(ml_scene(ml, mode, st, "cells")), ml_reference) for st in steps]
    assert err[2] < 0.01 and err[2] < err[0], err


def test_cells_with_skipping_give_the_same_image(ml):
    """Skipping is exact with cell-aligned segments too (the jump lies in an empty cube)."""
    sc = ml_scene(ml, "preint", 1.0, "cells", tf=2, empty_space_skipping=True)
    a, stats = sc.integrator().render_measured(sc)
    a = np.array(a)
    b = render(ml_scene(ml, "preint", 1.0, "cells", tf=2, empty_space_skipping=False))
    assert stats.skipping and stats.empty_fraction > 0.2            # there is something to skip
    assert np.abs(a - b).max() < 1e-5 and a.max() > 0.35


def test_cells_refuse_jitter(ml):
    with pytest.raises(Exception, match="jitter: only with segments = 'even'"):
        ml_scene(ml, "preint", 1.0, "cells", jitter=True)
    with pytest.raises(Exception, match="segments: unknown value 'faces'"):
        ml_scene(ml, "preint", 1.0, "faces")


def test_cubic_is_exact_on_the_piecewise_linear_profile(setup):
    """segments="cubic" on the z-profile: s along the ray is linear in each cell, its cubic
    degenerates and the parts are exact -- up to the table's bilinear interpolation, as the
    parts' ends fall between entries (1e-5 at 256^2 for parts of 1/8 voxel, falling as 1/N^2)."""
    err = [np.abs(pixel(setup, "cubic", table=n) - setup[2]).max() for n in (256, 2048)]
    assert err[0] < 5e-5 and err[1] < 5e-6 and err[1] < err[0] / 5, err


@pytest.mark.parametrize("mode", ["post", "preint", "preint_nosa", "preint_1d"])
def test_cubic_pieces_beat_linear_ones_in_perspective(ml, ml_reference, mode):
    """In a perspective view s(t) is a cubic inside each cell: pre-integrating the cubic's
    linear parts (from the same one fetch a piece) is at least 3x closer to the fine-step
    reference than the piece taken as linear, at one and two voxels."""
    for step in (1.0, 2.0):
        cells = rel_rmse(render(ml_scene(ml, mode, step, "cells")), ml_reference)
        cubic = rel_rmse(render(ml_scene(ml, mode, step, "cubic", cubic_parts=8)), ml_reference)
        assert cubic < cells / 3, (mode, step, cells, cubic)


def test_cubic_with_skipping_gives_the_same_image_and_counts_a_fetch_a_piece(ml):
    sc = ml_scene(ml, "preint", 1.0, "cubic", tf=2, empty_space_skipping=True)
    a = render(sc)
    b = render(ml_scene(ml, "preint", 1.0, "cubic", tf=2, empty_space_skipping=False))
    assert np.abs(a - b).max() < 1e-5 and a.max() > 0.35
    c, d = (ml_scene(ml, "preint", 1.0, seg, empty_space_skipping=False) for seg in ("cells", "cubic"))
    f_c, f_d = (sc.integrator().render_measured(sc, count_fetches=True)[1].fetches for sc in (c, d))
    # cells: the entry sample and one a piece; cubic: one a piece (the cell's 8 voxels)
    np.testing.assert_array_equal(f_d + 1, np.where(f_c > 0, f_c, 1))


def test_cubic_refuses_lighting(ml):
    """Cubic pieces carry no per-sample lighting; their gradients are issue 24's (test_exact)."""
    with pytest.raises(Exception, match="segments: 'cubic' renders the unlit volume"):
        ml_scene(ml, "preint", 1.0, "cubic", shading="phong")


def test_pre_cubic_converges_to_the_preclassified_model(ml):
    """pre with cubic pieces reads the 8 classified voxels of a cell once: its parts follow
    the trilinear (kappa, kappa c) along the ray, so at one voxel it is closer to the
    pre-classified model's fine-step reference than cells are, and it converges."""
    from preint import tables
    sc = ml_scene(ml, "pre", 1.0, "cubic", table_size=256)
    tab = tables.get_table("tf", medium_of(sc).tf, 256)
    ref = reference_image(ml_scene(ml, "pre", 1.0, "even", table_size=256), 1 / 64, field="preclassified",
                          tf_table=tab)[0]
    cells = rel_rmse(render(ml_scene(ml, "pre", 1.0, "cells", table_size=256)), ref)
    cubic = [rel_rmse(render(ml_scene(ml, "pre", st, "cubic", table_size=256)), ref) for st in (1.0, 0.25)]
    assert cubic[0] < cells / 2 and cubic[1] < cubic[0] / 2, (cells, cubic)


def test_cubic_pieces_cut_at_control_points_are_the_walk_and_the_reference(ml, ml_reference, monkeypatch):
    """The default (exact TF, one part a piece): the march cuts a monotone piece at each
    control point it crosses and composites the rest, a cubic of its own, in its next
    iteration.  The image is the walk's (no cut: the crossings walked inside the piece) to
    float32 precision, and as close to the fine-step reference (1.4e-6 here) as the walk's."""
    import drjit as dr
    import mitsuba as mi
    from preint import exact, tfeval
    cuts = dr.zeros(mi.UInt32, 1)
    first_crossing = exact.LinearTF.first_crossing

    def counted(self, p, u_a):
        out = first_crossing(self, p, u_a)
        dr.scatter_add(cuts, dr.select(out[0] < 1.0, mi.UInt32(1), mi.UInt32(0)), mi.UInt32(0))
        return out
    monkeypatch.setattr(exact.LinearTF, "first_crossing", counted)
    cut = render(ml_scene(ml, "preint", 1.0, "cubic"))
    assert int(np.array(cuts)[0]) > 100                      # the march did cut pieces
    monkeypatch.setattr(tfeval.ExactTF, "piece_cut", lambda self, cls, K: None)
    walked = render(ml_scene(ml, "preint", 1.0, "cubic"))
    assert np.abs(cut - walked).max() < 2e-6
    assert rel_rmse(cut, ml_reference) < 5e-6 and rel_rmse(walked, ml_reference) < 5e-6
