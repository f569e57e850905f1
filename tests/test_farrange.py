"""Far-range terrain map (issue 16): tiles on the ground, seen-before-felt labels, the range-aware
tile model and the log-odds fusion."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from furrow.farrange import (
    FarRangeError,
    FarRangeModel,
    TileSet,
    build_far_range_map,
    far_range_map,
    fuse_log_odds,
    label_tiles,
    view_weight,
)
from furrow.farrange.fusion import A_REF_RAD, R_HALF_M, accuracy_by_range
from furrow.farrange.tiles import (
    SOURCE_PLANE,
    SOURCE_STEREO,
    SOURCE_SURFACE,
    TILE_FEATURES,
    GroundSurface,
    ground_surface,
    tile_features,
    tile_keyframe,
    tile_layout,
)
from furrow.features.colour import lbp_histogram
from furrow.streams import Run


def _tiles(xyz: np.ndarray, t_ns: np.ndarray, range_m: np.ndarray | None = None) -> TileSet:
    n = len(xyz)
    ts = TileSet.empty(0.5)
    ts.features = np.zeros((n, len(TILE_FEATURES)))
    ts.xyz_m = np.asarray(xyz, float)
    ts.range_m = np.full(n, 3.0) if range_m is None else np.asarray(range_m, float)
    ts.view_angle_rad = np.full(n, 0.3)
    ts.t_ns = np.asarray(t_ns, np.int64)
    ts.source = np.zeros(n, np.uint8)
    ts.rgb = np.zeros((n, 3), np.uint8)
    ts.keyframe = np.zeros(n, np.int64)
    return ts


# ------------------------------------------------------------------------------------ fusion
def test_fused_posterior_is_the_normalised_product_of_the_views():
    rng = np.random.default_rng(0)
    n_cells, n_cls = 5, 3
    cell = np.array([0, 0, 0, 1, 1, 3, 4, 4, 4, 4])
    p = rng.dirichlet(np.ones(n_cls), size=cell.size) * 0.9 + 0.1 / n_cls  # all >= P_MIN
    post, wsum = fuse_log_odds(cell, p, np.ones(cell.size), n_cells)
    for c in range(n_cells):
        rows = cell == c
        if not rows.any():
            assert np.isnan(post[c]).all()
            continue
        prod = p[rows].prod(axis=0)
        assert np.allclose(post[c], prod / prod.sum())
        assert wsum[c] == rows.sum()
    # weighted: P proportional to prod p^w
    w = rng.uniform(0.1, 1.0, cell.size)
    post_w, _ = fuse_log_odds(cell, p, w, n_cells)
    rows = cell == 4
    expect = np.prod(p[rows] ** w[rows][:, None], axis=0)
    assert np.allclose(post_w[4], expect / expect.sum())
    # clipping: a view that rules a class out cannot veto it: P_MIN floor
    post_c, _ = fuse_log_odds(np.array([0, 0]), np.array([[1.0, 0.0], [0.3, 0.7]]), np.ones(2), 1)
    assert 0 < post_c[0, 1] < post_c[0, 0]


def test_view_weight_falls_with_range_and_grazing():
    steep = np.radians(30.0)
    assert view_weight(0.0, steep) == pytest.approx(1.0)
    assert view_weight(R_HALF_M, steep) == pytest.approx(0.5)
    r = np.linspace(0, 20, 21)
    assert np.all(np.diff(view_weight(r, steep)) < 0)
    # below the reference grazing angle the weight scales with sin(angle)
    a = A_REF_RAD / 2
    assert view_weight(0.0, a) == pytest.approx(np.sin(a) / np.sin(A_REF_RAD))


def test_build_map_fuses_views_per_cell_with_nearest_range_and_path_strip():
    ts = _tiles(np.array([[1.0, 1.0, 0.0], [5.0, 1.0, 0.0]]), np.array([0, 0]))
    ts.view_tile = np.array([0, 0, 1, 1])
    ts.view_ij = np.array([[2, 2], [2, 2], [10, 2], [11, 2]])
    ts.view_range_m = np.array([2.0, 6.0, 12.0, 12.0], np.float32)
    ts.view_cell_angle_rad = np.full(4, 0.5, np.float32)
    ts.view_rgb = np.array([[10, 20, 30], [30, 40, 50], [0, 0, 0], [0, 0, 0]], np.uint8)
    ts.dem_xyz_m = np.array([[1.1, 1.1, 0.2], [1.2, 1.2, 0.4], [1.3, 1.1, 0.3]], np.float32)
    proba = np.array([[0.8, 0.2], [0.3, 0.7]])
    path = np.array([[0.0, -3.0], [8.0, -3.0]])
    fm = build_far_range_map(ts, proba, ["a", "b"], path, 0.7)
    ix, iy, ok = fm.cell_of(np.array([[1.25, 1.25], [5.25, 1.25], [0.0, -3.0], [3.0, 1.75]]))
    assert ok.all()
    w = view_weight(np.array([2.0, 6.0]), 0.5)
    pa = 0.8 ** w.sum()
    pb = 0.2 ** w.sum()
    assert fm.proba[ix[0], iy[0]] == pytest.approx([pa / (pa + pb), pb / (pa + pb)], rel=1e-5)
    assert fm.n_views[ix[0], iy[0]] == 2
    assert fm.nearest_range_m[ix[0], iy[0]] == 2.0
    assert fm.label[ix[0], iy[0]] == 0 and fm.label[ix[1], iy[1]] == 1
    # one far view is tempered towards uniform: 0.7^w / (0.7^w + 0.3^w)
    w12 = float(view_weight(12.0, 0.5))
    assert fm.confidence[ix[1], iy[1]] == pytest.approx(0.7**w12 / (0.7**w12 + 0.3**w12))
    assert list(fm.rgb[ix[0], iy[0]]) == [20, 30, 40]
    assert fm.dem_m[ix[0], iy[0]] == pytest.approx(0.3)
    assert fm.on_path[ix[2], iy[2]] and not fm.on_path[ix[0], iy[0]]
    assert fm.label[ix[3], iy[3]] == -1 and np.isnan(fm.confidence[ix[3], iy[3]])
    # against a truth raster: cell (1.25, 1.25) is "a", (5.25, 1.25) is "a" too (wrong)
    truth = {
        "labels": np.zeros((40, 20), np.uint8),
        "class_names": np.array(["a", "b"]),
        "cell_size_m": 0.25,
        "origin_xy_m": np.array([-1.0, -1.0]),
    }
    acc = accuracy_by_range(fm, truth, bins=((0, 5), (5, 20)))
    assert acc["bins"][0] == {"range_m": [0.0, 5.0], "accuracy": 1.0, "n_cells": 1}
    assert acc["bins"][1]["accuracy"] == 0.0 and acc["bins"][1]["n_cells"] == 2
    assert acc["mapped_area_m2"] == pytest.approx(3 * 0.25)


# ------------------------------------------------------------------------------------ labels
def test_label_tiles_only_tiles_seen_before_the_patch_was_entered():
    patches = pd.DataFrame(
        {
            "t_start_ns": [100, 200],
            "t_end_ns": [200, 300],
            "centre_x_m": [0.0, 0.7],
            "centre_y_m": [0.0, 0.0],
            "yaw_rad": [0.0, 0.0],
            "length_m": [0.7, 0.7],
            "width_m": [0.7, 0.7],
            "label": ["gravel", "dirt_road"],
            "predicted_label": ["gravel", ""],
        }
    )
    xyz = np.array(
        [
            [0.1, 0.2, 0.0],  # in patch 0, seen at 50 < 100: labelled
            [0.1, 0.2, 0.0],  # same ground seen at 150, after entering: not
            [0.8, -0.3, 0.0],  # patch 1 seen at 150 < 200
            [0.8, 0.5, 0.0],  # beside patch 1 (|y| > 0.35)
            [0.3, 0.0, 0.0],  # patch 0 edge, seen at 99
        ]
    )
    t = np.array([50, 150, 150, 150, 99])
    ts = _tiles(xyz, t)
    assert list(label_tiles(ts, patches, "label")) == ["gravel", "", "dirt_road", "", "gravel"]
    # a patch without a predicted label gives none
    assert list(label_tiles(ts, patches, "predicted_label")) == ["gravel", "", "", "", "gravel"]


# ------------------------------------------------------------------------------------- model
def _range_shifted(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """Two classes whose appearance drifts with range (haze, scale): class b at range r
    looks like class a at range r + 6 m; blind to the range, they overlap."""
    r = rng.uniform(1, 20, n)
    y = rng.integers(0, 2, n)
    f = np.zeros((n, len(TILE_FEATURES)))
    f[:, 0] = 0.1 * r + 0.6 * y + rng.normal(0, 0.12, n)
    f[:, 1:] = rng.normal(0, 1, (n, len(TILE_FEATURES) - 1))
    return f, r, np.where(y == 1, "b", "a").astype(object)


def test_range_aware_model_beats_a_range_blind_one_when_appearance_drifts_with_range():
    rng = np.random.default_rng(1)
    f, r, y = _range_shifted(rng, 3000)
    ft, rt, yt = _range_shifted(rng, 3000)
    aware = FarRangeModel().fit(f, r, y)
    blind = FarRangeModel(range_aware=False).fit(f, r, y)
    acc_a = np.mean(aware.predict(ft, rt) == yt)
    acc_b = np.mean(blind.predict(ft, rt) == yt)
    assert acc_a > 0.95
    assert acc_a > acc_b + 0.1
    assert aware.class_names == ["a", "b"]
    assert aware.predict_proba(ft, rt).shape == (3000, 2)


def test_model_round_trip_single_class_and_bad_files(tmp_path):
    rng = np.random.default_rng(2)
    f, r, y = _range_shifted(rng, 400)
    y[:50] = ""  # unlabelled tiles are left out
    m = FarRangeModel().fit(f, r, y)
    assert m.n_train == 350
    path = m.save(tmp_path / "far.joblib")
    m2 = FarRangeModel.load(path)
    assert np.allclose(m2.predict_proba(f, r), m.predict_proba(f, r))
    one = FarRangeModel().fit(f, r, np.full(400, "gravel", object))
    assert one.class_names == ["gravel"] and np.all(one.predict_proba(f, r) == 1.0)
    from furrow.errors import ClassifierError, DataError

    (tmp_path / "bad.joblib").write_bytes(b"not a model")
    with pytest.raises(ClassifierError, match="cannot read"):
        FarRangeModel.load(tmp_path / "bad.joblib")
    with pytest.raises(DataError, match="no labelled tile"):
        FarRangeModel().fit(f, r, np.full(400, "", object))


# ------------------------------------------------------------------------------------- tiles
def test_tile_features_lbp_matches_the_image_histogram():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (40, 48, 3), dtype=np.uint8)
    ids = np.full((40, 48), -1, np.int32)
    ids[8:24, 0:16], ids[8:24, 16:32], ids[24:28, 0:16] = 0, 1, 2
    feats, rgb = tile_features(img, ids, 3)
    grey = (img.astype(float) @ np.array([0.299, 0.587, 0.114])) / 255.0
    lbp = slice(8, 18)
    assert np.allclose(feats[0, lbp], lbp_histogram(grey[8:24, 0:16]))
    assert np.allclose(feats[2, lbp], lbp_histogram(grey[24:28, 0:16]))
    assert np.allclose(rgb[1], img[8:24, 16:32].reshape(-1, 3).mean(0), atol=0.5)


def test_tile_set_save_load_and_concatenate(tmp_path):
    ts = _tiles(np.ones((3, 3)), np.array([1, 2, 3]))
    ts.features[:, 0] = [0.1, 0.2, 0.3]
    path = ts.save(tmp_path / "tiles.npz")
    back = TileSet.load(path)
    assert np.allclose(back.features, ts.features) and list(back.t_ns) == [1, 2, 3]
    assert back.cell_m == 0.5 and back.feature_names == TILE_FEATURES
    both = TileSet.concatenate([ts, back])
    assert len(both) == 6
    from furrow.errors import ReaderError

    (tmp_path / "x.npz").write_bytes(b"zz")
    with pytest.raises(ReaderError, match="tile set"):
        TileSet.load(tmp_path / "x.npz")


def test_far_range_map_needs_stereo():
    from furrow.config import FurrowConfig
    from furrow.streams import GroundTruth

    run = Run(name="r", ground_truth=GroundTruth(t_ns=np.arange(3, dtype=np.int64)))
    with pytest.raises(FarRangeError, match="no stereo"):
        far_range_map(run, None, None, FurrowConfig())


def test_layout_tiles_get_shorter_far_away():
    from furrow.config import FurrowConfig
    from furrow.sim.sensors import stereo_calibration

    cal = stereo_calibration(320, 240)
    lay = tile_layout(cal, FurrowConfig().sensors.T_body_cam(), 20.0, 16)
    h = lay.band_v[:, 1] - lay.band_v[:, 0]
    assert h.max() == 16 and h.min() >= 4 and h[0] < h[-1]
    assert np.all(lay.band_v[1:, 0] == lay.band_v[:-1, 1]) and lay.band_v[-1, 1] == 240
    assert lay.col_u.size == 20


# ----------------------------------------------------------------------- against the simulator
@pytest.fixture(scope="module")
def sim_frame():
    from furrow.sim import build_run

    sim = build_run("mixed", seed=1, duration_s=8.0, resolution=(320, 240))
    return sim


@pytest.mark.slow
def test_tiles_land_on_the_simulated_ground(sim_frame):
    """Tile ground centres against the simulator's truth (true poses): heights against
    Terrain.geometry at the tile's x, y, positions against the renderer's ray-ground hit of
    the tile's centre pixel. Stereo depth at 5-10 m is good to ~0.1 px of disparity; the
    plane beyond follows the ground's undulation only to first order."""
    sim = sim_frame
    st, cfg = sim.run.stereo, sim.config
    T_bc = cfg.sensors.T_body_cam()
    lay = tile_layout(st.calibration, T_bc, 20.0, 16)
    i = 40
    T = sim.T_world_body(float(sim.camera_t_s[i]))
    left, right = st.pair(i)
    kt = tile_keyframe(
        left, right, st.calibration, T, T_bc, lay,
        far_range_m=20.0, stereo_range_m=8.0, clearance_m=0.13, cell_m=0.25,
    )  # fmt: skip
    assert kt.tile.size > 0.6 * lay.n_tiles
    z_true = sim.terrain.geometry(kt.xyz_m[:, 0], kt.xyz_m[:, 1])[0]
    dz = np.abs(kt.xyz_m[:, 2] - z_true)
    near = kt.range_m < 10
    assert np.median(dz[near]) < 0.03
    assert np.median(dz[kt.range_m < 5]) < 0.01
    rc = sim.renderer.raycast(sim.renderer.T_world_cam(T), T)
    uc, vc = lay.centres_px()
    pix = vc[kt.tile] * st.calibration.width + uc[kt.tile]
    dxy = np.hypot(rc["x"][pix] - kt.xyz_m[:, 0], rc["y"][pix] - kt.xyz_m[:, 1])
    assert np.median(dxy[kt.range_m < 5]) < 0.03
    assert np.median(dxy[near]) < 0.1
    # relative error along the ray stays a small share of the range out to 20 m
    assert np.median(dxy / kt.range_m) < 0.06
    assert (kt.source == SOURCE_STEREO).sum() > 0 and (kt.source == SOURCE_SURFACE).sum() > 0
    assert np.all(kt.range_m <= 20.0)
    # every view lies on a kept tile, within range
    # a view is a cell centre inside a tile that reaches 20 m: up to half a cell beyond
    assert kt.view_tile.min() >= 0 and kt.view_range_m.max() <= 20.0 + 0.25


@pytest.mark.slow
def test_far_tiles_on_the_stereo_ground_surface_beat_the_plane(sim_frame):
    """Issue 25: at 10-20 m a tile put on the keyframe's ground surface (the plane corrected by
    the far stereo) lands nearer the renderer's ray-ground hit than on the plane alone (the
    placement before, ``far_stereo=False``), which misses the undulation by ~1 m along the ray."""
    sim = sim_frame
    st, cfg = sim.run.stereo, sim.config
    T_bc = cfg.sensors.T_body_cam()
    lay = tile_layout(st.calibration, T_bc, 20.0, 16)
    uc, vc = lay.centres_px()
    err: dict[bool, list[np.ndarray]] = {True: [], False: []}
    for i in (20, 60):
        T = sim.T_world_body(float(sim.camera_t_s[i]))
        left, right = st.pair(i)
        rc = sim.renderer.raycast(sim.renderer.T_world_cam(T), T)
        for far_stereo in (True, False):
            kt = tile_keyframe(
                left, right, st.calibration, T, T_bc, lay, far_range_m=20.0,
                stereo_range_m=8.0, clearance_m=0.13, cell_m=0.25, far_stereo=far_stereo,
            )  # fmt: skip
            pix = vc[kt.tile] * st.calibration.width + uc[kt.tile]
            dxy = np.hypot(rc["x"][pix] - kt.xyz_m[:, 0], rc["y"][pix] - kt.xyz_m[:, 1])
            far = kt.range_m >= 10
            err[far_stereo].append(dxy[far])
            expected = SOURCE_SURFACE if far_stereo else SOURCE_PLANE
            # beyond the stereo range (depth 8 m): the surface, or the plane alone
            assert np.all(np.isin(kt.source[kt.range_m > 10], [SOURCE_STEREO, expected]))
            assert (kt.source[far] == expected).mean() > 0.9
    surface, plane = (np.median(np.concatenate(err[k])) for k in (True, False))
    assert plane > 0.8  # the plane: about 1.2 m on this route
    assert surface < 0.5 and surface < 0.5 * plane  # the surface: about 0.35 m


def test_ground_surface_follows_a_bump_on_the_plane():
    """Points on z = 0.1 x (the plane) plus a 0.2 m step beyond x = 10 m: the surface has the
    plane's height near, the step far, and a ray meets it where the step begins to hold."""
    x, y = np.meshgrid(np.arange(0.05, 20, 0.1), np.arange(-6, 6, 0.1), indexing="ij")
    z = 0.1 * x + np.where(x > 10, 0.2, 0.0)
    surf = ground_surface(np.column_stack([x.ravel(), y.ravel(), z.ravel()]), [0.1, 0, 0], 20.0)
    assert isinstance(surf, GroundSurface)
    h, has = surf.height(np.array([3.0, 15.0]), np.array([0.0, 1.0]))
    assert has.all() and h == pytest.approx([0.3, 1.7], abs=1e-9)
    # a ray from 2 m up, sinking 0.15 m per m onto the plane (the plane alone: hit at 13.3 m,
    # the step fully: 12.0 m; the surface ramps the step over a cell or two)
    t, ok = surf.intersect(np.array([0.0, 0.0, 2.0]), np.array([[1.0, 0.0, 0.1 - 0.15]]), 40.0)
    assert ok[0] and 12.0 - 0.05 < t[0] < 2.0 / 0.15 - 0.5
    # without points the surface is the plane, and says it has no correction there
    bare = ground_surface(np.zeros((0, 3)), [0.1, 0, 0], 20.0)
    h, has = bare.height(np.array([15.0]), np.array([0.0]))
    assert not has.any() and h == pytest.approx([1.5])
    t, ok = bare.intersect(np.array([0.0, 0.0, 2.0]), np.array([[1.0, 0.0, 0.02]]), 400.0)
    assert not ok[0] and t[0] == pytest.approx(2.0 / 0.08)


class _TruthPoses:
    """The simulator's true poses in the shape far_range_map reads from a SmoothedRun."""

    def __init__(self, sim) -> None:
        from furrow.sim.simulate import T0_NS

        self.sim, self.t0 = sim, T0_NS
        self.t_ns = T0_NS + np.rint(sim.motion.t_s[::20] * 1e9).astype(np.int64)
        self.T_world_body = self.interpolate(self.t_ns)["T_world_body"]
        self.position_xyz_m = self.T_world_body[:, :3, 3]

    def interpolate(self, t_ns):
        t = np.atleast_1d(t_ns)
        return {"T_world_body": np.stack([self.sim.T_world_body((v - self.t0) * 1e-9) for v in t])}


def _truth_patches(sim, poses) -> pd.DataFrame:
    """0.7 m patches of the drive with their true labels and footprints."""
    from furrow.features.patches import patch_footprints

    gt = sim.run.ground_truth
    d = gt.extra["distance"]
    k = np.floor(d / 0.7).astype(int)
    rows = []
    for p in np.unique(k):
        idx = np.flatnonzero(k == p)
        if d[idx[-1]] - d[idx[0]] > 0.6:
            rows.append((gt.t_ns[idx[0]], gt.t_ns[idx[-1]], gt.labels[idx[len(idx) // 2]]))
    tab = pd.DataFrame(rows, columns=["t_start_ns", "t_end_ns", "label"])
    interp = lambda t: poses.interpolate(t)["T_world_body"]  # noqa: E731
    return patch_footprints(tab, poses.t_ns, poses.T_world_body, sim.config, interpolate=interp)


@pytest.mark.slow
def test_self_supervised_far_range_map_of_a_simulated_run(tmp_path):
    """Three terrains of 4 m, true poses and truth-labelled patches: the far-range map covers
    tens of times the path strip, is right on most ground it never drove on, and its DEM
    follows the true ground."""
    from furrow.farrange import dem_rmse
    from furrow.sim import build_run

    route = {
        "name": "three",
        "segments": [{"terrain": t, "length_m": 4.0} for t in ("dirt_road", "gravel", "ploughed")],
        "speed_m_s": 0.5,
    }
    sim = build_run(route, seed=4, resolution=(320, 240))
    poses = _TruthPoses(sim)
    res = far_range_map(sim.run, poses, _truth_patches(sim, poses), sim.config)
    assert res.column == "label" and res.model.class_names == ["dirt_road", "gravel", "ploughed"]
    acc = accuracy_by_range(res.map, sim.label_map())
    assert acc["area_ratio"] > 10
    # seed 4: 0.93 within 5 m; 0.37 over 0-20 m against the truth raster of the whole
    # visible area (the route's box + 25 m): on a 12 m route most far cells lie beyond its
    # ends, seen only from far off. bench/far_range.py measures the far bins on parcels.
    assert acc["bins"][0]["accuracy"] > 0.8 and acc["accuracy"] > 0.3
    dem = dem_rmse(res.map, sim.terrain.geometry, within_m=10)
    assert dem["n_cells"] > 500 and dem["median_abs_m"] < 0.03
    back = TileSet.load(res.tiles.save(tmp_path / "tiles.npz"))
    assert len(back) == len(res.tiles) and back.view_tile.size == res.tiles.view_tile.size
