"""Detection, error budget, severity grid and suspect clustering on constructed inputs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from test_detect_support import PinholeCam, pinhole_to_ground

from tarspot import detect as D
from tarspot.geo.earth import Origin, geodetic_to_ned

ORIGIN = Origin(40.0, -88.0, 200.0, "wgs84")
CAM = PinholeCam()


def pose(**kw):
    base = dict(frame_index=7, t_video_s=1.0, t_log_s=11.0, north_m=0.0, east_m=0.0,
                down_m=-10.0, height_m=10.0)
    base.update(kw)
    return D.ViewPose(**base)


def blob_mask(u0, v0, w, h, shape=(360, 640)):
    m = np.zeros(shape, bool)
    m[v0:v0 + h, u0:u0 + w] = True
    return m


def test_nadir_blob_geometry_image_top_is_north():
    m = blob_mask(320 - 5 + 100, 180 - 5 - 60, 10, 10)  # right of centre and above it
    det = D.detect_frame(m, pose(), CAM, origin=ORIGIN, project=pinhole_to_ground)
    assert len(det) == 1
    r = det.iloc[0]
    gsd = 10.0 / 320.0
    # centroid at (u,v) = (419.5, 119.5): east = (419.5-320)*gsd, north = (180-119.5)*gsd
    assert r.east_m == pytest.approx(99.5 * gsd, abs=1e-9)
    assert r.north_m == pytest.approx(60.5 * gsd, abs=1e-9)
    assert r.area_px == 100
    assert r.area_m2 == pytest.approx(100 * gsd**2, rel=1e-9)
    assert r.gsd_m == pytest.approx(gsd, rel=1e-9)
    assert (r.bbox_u0_px, r.bbox_v0_px, r.bbox_u1_px, r.bbox_v1_px) == (415, 115, 425, 125)
    # lat/lon agree with the projection of the local offset
    n, e, _ = geodetic_to_ned(r.lat_deg, r.lon_deg, ORIGIN.alt_m, ORIGIN)
    assert n == pytest.approx(r.north_m, abs=1e-3) and e == pytest.approx(r.east_m, abs=1e-3)
    # window twice the box: 100 dry pixels in a 20x20 window
    assert r.dry_frac == pytest.approx(0.25)
    assert r.frame_index == 7 and r.t_log_s == 11.0


def test_yaw_90_turns_image_top_east_and_small_blobs_dropped():
    m = blob_mask(315, 80, 10, 10) | blob_mask(10, 10, 1, 1)
    det = D.detect_frame(m, pose(yaw_rad=math.pi / 2), CAM, origin=ORIGIN,
                         project=pinhole_to_ground, min_area_px=4)
    assert len(det) == 1
    assert det.iloc[0].east_m == pytest.approx(95.5 / 32) and abs(det.iloc[0].north_m) < 0.02


def test_off_nadir_cut_and_empty_inputs():
    m = blob_mask(0, 0, 6, 6)
    det = D.detect_frame(m, pose(), CAM, origin=ORIGIN, project=pinhole_to_ground,
                         max_off_nadir_deg=20)
    assert len(det) == 0 and list(det.columns) == list(D.DETECTION_COLUMNS)
    assert len(D.detect_frame(np.zeros((360, 640), bool), pose(), CAM, origin=ORIGIN,
                              project=pinhole_to_ground)) == 0
    assert len(D.detect_frame(m, pose(height_m=-1.0), CAM, origin=ORIGIN,
                              project=pinhole_to_ground)) == 0


def test_error_budget_matches_notes_monte_carlo():
    b = D.ErrorBudget(gps_sigma_m=1.5, tilt_sigma_deg=1, yaw_sigma_deg=3, height_sigma_m=1,
                      canopy_sigma_m=0, focal_rel_sigma=0, sync_sigma_s=0)
    assert float(b.drms_m(height_m=10, off_nadir_rad=0.0)) == pytest.approx(2.14, abs=0.01)
    th = math.atan(10.5 / 10)
    assert float(b.drms_m(height_m=10, off_nadir_rad=th)) == pytest.approx(2.47, abs=0.03)


def test_error_budget_monte_carlo_agrees():
    rng = np.random.default_rng(3)
    b = D.ErrorBudget(gps_sigma_m=1.0, tilt_sigma_deg=2, yaw_sigma_deg=3, height_sigma_m=1,
                      canopy_sigma_m=0, focal_rel_sigma=0, sync_sigma_s=0)
    u, v, H = 560.0, 180.0, 10.0
    n0, e0, _ = pinhole_to_ground(CAM, u, v, height_m=H)
    k = 4000
    errs = np.empty((k, 2))
    for i in range(k):
        r, p, y = np.radians(rng.normal(0, [2, 2, 3]))
        h = H + rng.normal(0, 1)
        n, e, _ = pinhole_to_ground(CAM, u, v, roll_rad=r, pitch_rad=p, yaw_rad=y, height_m=h)
        errs[i] = [n - n0 + rng.normal(0, 1), e - e0 + rng.normal(0, 1)]
    mc = math.sqrt(np.mean(np.sum(errs**2, axis=1)))
    th = math.atan(math.hypot(n0, e0) / H)
    assert float(b.drms_m(height_m=H, off_nadir_rad=th)) == pytest.approx(mc, rel=0.08)


def test_no_attitude_and_sync_increase_sigma():
    b = D.ErrorBudget()
    base = float(b.drms_m(height_m=10, off_nadir_rad=0.3))
    assert float(b.drms_m(height_m=10, off_nadir_rad=0.3, attitude_known=False)) > base + 0.5
    assert float(b.drms_m(height_m=10, off_nadir_rad=0.3, speed_m_s=10, rate_rad_s=1)) > base
    assert D.gps_sigma_for_fix(6, 1.27) < 0.1 < D.gps_sigma_for_fix(3, 1.27)


def test_cell_coverage_conserves_area():
    m = blob_mask(100, 100, 40, 20)
    g = D.GridSpec(cell_m=5.0)
    cells = D.frame_cell_coverage(m, pose(north_m=2.5, east_m=1.0), CAM, g, step_px=8,
                                  project=pinhole_to_ground)
    gsd = 10.0 / 320.0
    assert cells["observed_m2"].sum() == pytest.approx(640 * 360 * gsd**2, rel=1e-9)
    assert cells["dry_m2"].sum() == pytest.approx(800 * gsd**2, rel=1e-9)
    # dry area sits in the cell under the blob
    top = cells.sort_values("dry_m2").iloc[-1]
    n_blob, e_blob = 2.5 + (180 - 110) * gsd, 1.0 + (120 - 320) * gsd
    i, j = g.cell_of(np.array([n_blob]), np.array([e_blob]))
    assert (top.cell_i, top.cell_j) == (i[0], j[0])


def test_severity_grid_average_over_looks_and_classes():
    g = D.GridSpec(cell_m=5.0)
    cam = PinholeCam(width=320, height=320, fx=320, fy=320, cx=160, cy=160)  # 10x10 m footprint
    sick = np.zeros((320, 320), bool)
    sick[:160, :160] = True  # NW quarter: north-west 5x5 m cell entirely dry
    frames = [
        D.frame_cell_coverage(sick, pose(frame_index=1), cam, g, project=pinhole_to_ground),
        D.frame_cell_coverage(np.zeros_like(sick), pose(frame_index=2), cam, g,
                              project=pinhole_to_ground),
    ]
    grid = D.severity_grid(pd.concat(frames), g, origin=ORIGIN)
    assert len(grid) == 4
    nw = grid[(grid.cell_i == 0) & (grid.cell_j == -1)].iloc[0]
    assert nw.dry_frac == pytest.approx(0.5)  # dry in one of two looks
    assert nw.n_looks == 2 and nw.severity == 3
    assert (grid[(grid.cell_i != 0) | (grid.cell_j != -1)].severity == 0).all()
    assert nw.observed_frac == pytest.approx(1.0)
    # centre of that cell is 2.5 m north and 2.5 m west of the origin
    assert nw.north_m == pytest.approx(2.5) and nw.east_m == pytest.approx(-2.5)


def test_severity_grid_full_looks_only_ignores_border_slivers():
    # A cell seen whole once (nothing dry) and in a 2.5 m² sliver at another frame's border that
    # is half dry-coloured: with full_looks_only the sliver does not make the cell infected.
    g = D.GridSpec(cell_m=5.0)
    cells = pd.DataFrame({
        "frame_index": [1, 2, 1],
        "cell_i": [0, 0, 1],
        "cell_j": [0, 0, 0],
        "observed_m2": [25.0, 2.5, 2.5],
        "dry_m2": [0.0, 1.25, 1.25],
    })
    default = D.severity_grid(cells, g, origin=ORIGIN, min_observed_frac=0.05)
    assert default[default.cell_i == 0].iloc[0].dry_frac == pytest.approx(1.25 / 27.5)
    grid = D.severity_grid(cells, g, origin=ORIGIN, min_observed_frac=0.05, full_looks_only=True)
    a = grid[(grid.cell_i == 0)].iloc[0]
    assert a.dry_frac == 0.0 and a.severity == 0 and a.n_looks == 1
    assert a.observed_m2 == pytest.approx(25.0)
    # a cell seen only in slivers keeps them (nothing better is known)
    b = grid[(grid.cell_i == 1)].iloc[0]
    assert b.n_looks == 0 and b.dry_frac == pytest.approx(0.5) and b.severity == 3


def test_severity_background_raises_class1_limit_only_when_asked_and_capped():
    fixed = D.SeverityClasses()
    assert fixed.background(np.full(20, 0.004)) == 0.0
    assert fixed.classify(np.array([0.0005, 0.002]), 0.004).tolist() == [0, 1]
    adaptive = D.SeverityClasses(background_k=2.0, background_q=0.5)
    frac = np.r_[np.full(15, 0.0015), np.full(5, 0.02)]  # soil background 0.15 %, 5 sick cells
    bg = adaptive.background(frac)
    assert bg == pytest.approx(0.0015)
    assert adaptive.class1_limit(bg) == pytest.approx(0.003)
    assert adaptive.classify(np.array([0.002, 0.004, 0.02]), bg).tolist() == [0, 1, 2]
    assert adaptive.class1_limit(0.5) == pytest.approx(0.01)  # never above class 2's limit
    assert adaptive.background(np.full(3, 0.01)) == 0.0  # too few cells to estimate


def test_grid_rotation_and_ccw_corners():
    g = D.GridSpec(cell_m=5.0, azimuth_rad=math.radians(30))
    c = g.corners(np.array([0, 3]), np.array([0, -2]))
    for ring in c:
        x, y = ring[:, 1], ring[:, 0]  # east, north on a map
        area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        assert area2 / 2 == pytest.approx(25.0)  # CCW positive
    n, e = g.centres(np.array([3]), np.array([-2]))
    i, j = g.cell_of(n, e)
    assert (i[0], j[0]) == (3, -2)


def test_track_azimuth_lawnmower():
    az = math.radians(30)
    legs = []
    for k in range(4):
        a = np.linspace(0, 50, 20) if k % 2 == 0 else np.linspace(50, 0, 20)
        x = np.full(20, 10.0 * k)
        legs.append(np.column_stack([a * math.cos(az) - x * math.sin(az),
                                     a * math.sin(az) + x * math.cos(az)]))
    t = np.vstack(legs)
    assert math.degrees(D.track_azimuth_rad(t[:, 0], t[:, 1])) == pytest.approx(30, abs=3)


def _dets(points, sigma, frames):
    rows = []
    for k, (n, e, f, s) in enumerate(zip(points[:, 0], points[:, 1], frames, sigma)):
        rows.append(dict(frame_index=f, t_video_s=f / 30, t_log_s=f / 30 + 5, blob=1, area_px=20,
                         area_m2=0.01 * (k + 1), dry_frac=0.1 + 0.01 * k, score=0.1 + 0.01 * k,
                         u_px=0, v_px=0, bbox_u0_px=0, bbox_v0_px=0, bbox_u1_px=1, bbox_v1_px=1,
                         north_m=n, east_m=e, lat_deg=0, lon_deg=0, off_nadir_rad=0.1,
                         gsd_m=0.01, sigma_m=s, sharpness=1.0))
    return pd.DataFrame(rows)


def test_aggregate_two_plants_weighted():
    rng = np.random.default_rng(0)
    a = np.array([0.0, 0.0]) + rng.normal(0, 0.2, (6, 2))
    b = np.array([12.0, 4.0]) + rng.normal(0, 0.2, (4, 2))
    pts = np.vstack([a, b])
    sig = np.full(len(pts), 0.5)
    sig[0] = 0.1  # one precise look dominates plant A
    d = _dets(pts, sig, frames=list(range(10)))
    s = D.aggregate(d, origin=ORIGIN, options=D.ClusterOptions(gps_sigma_m=0.0))
    assert len(s) == 2
    assert set(s.n_hits) == {6, 4}
    sa = s[s.n_hits == 6].iloc[0]
    w = 1 / sig[:6] ** 2
    assert sa.north_m == pytest.approx(np.sum(w * a[:, 0]) / w.sum())
    assert sa.status == "confirmed" and sa.n_frames == 6
    assert sa.score_max == pytest.approx(0.15)
    assert list(s.suspect_id) == [1, 2] and s.score_max.is_monotonic_decreasing
    assert (s.sigma_m >= s.spread_m).all()


def test_aggregate_respects_uncertainty_and_max_link():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [30.0, 0.0], [31.0, 0.0]])
    # precise pair 1 m apart: separate; vague pair 1 m apart: merged
    d = _dets(pts, [0.05, 0.05, 1.0, 1.0], frames=[1, 2, 3, 4])
    s = D.aggregate(d, origin=ORIGIN, options=D.ClusterOptions(min_link_m=0.2, gps_sigma_m=0.0))
    assert sorted(s.n_hits) == [1, 1, 2]
    assert set(s[s.n_hits == 1].status) == {"tentative"}
    # a chain of points 2 m apart with huge sigma is cut by max_link
    chain = np.column_stack([np.arange(10) * 3.0, np.zeros(10)])
    s2 = D.aggregate(_dets(chain, [5.0] * 10, list(range(10))), origin=ORIGIN)
    assert len(s2) == 10


def test_shared_gps_bias_links_close_looks_not_distant_passes():
    o = D.ClusterOptions(gps_sigma_m=1.27, gps_corr_s=60.0)
    s = np.full(2, 1.85)  # DRMS: mostly GNSS (2 * 1.27**2 = 3.2 of 3.42)
    near_t = D.link_radius_m(s[:1], s[1:], np.array([1.0]), o)[0]
    far_t = D.link_radius_m(s[:1], s[1:], np.array([600.0]), o)[0]
    assert near_t < 1.5 and far_t == o.max_link_m
    # a dense carpet of detections is cut into bins, not one field-sized suspect
    g = np.stack(np.meshgrid(np.arange(0, 20, 0.25), np.arange(0, 20, 0.25)), -1).reshape(-1, 2)
    lab = D.cluster_labels(g[:, 0], g[:, 1], np.full(len(g), 0.3), D.ClusterOptions(gps_sigma_m=0.0))
    sizes = pd.Series(lab).value_counts()
    assert len(sizes) > 20 and sizes.max() <= (2.5 / 0.25 + 1) ** 2


def test_aggregate_empty():
    s = D.aggregate(pd.DataFrame(columns=list(D.DETECTION_COLUMNS)), origin=ORIGIN)
    assert len(s) == 0 and list(s.columns) == list(D.SUSPECT_COLUMNS)


def test_grid_min_area_drops_specks_from_the_grid_but_not_blobs():
    from tarspot.pipeline import FrameContext, process_frame

    cam = PinholeCam(width=320, height=320, fx=320, fy=320, cx=160, cy=160)  # GSD 3.125 cm
    bits = np.zeros((320, 320), np.uint8)
    bits[20:40, 20:40] = 1  # a 0.39 m² dry patch
    bits[200:300:10, 200:300:10] = 1  # 100 one-pixel specks (0.001 m² each)
    image = np.full((320, 320, 3), 120, np.uint8)  # grey: no vegetation

    def grid_dry(min_area_m2):
        ctx = FrameContext(camera=cam, origin=ORIGIN, budget=D.ErrorBudget(), grid=D.GridSpec(5.0),
                           set_names=("lab",), map_set="lab", open_px=0, min_area_px=1,
                           max_off_nadir_deg=80.0, canopy_radius_m=0.0, project=pinhole_to_ground,
                           grid_min_area_m2=min_area_m2)
        _, det, cells, _ = process_frame(image, bits, pose(), ctx)
        return cells["dry_m2"].sum(), len(det)

    all_dry, n_all = grid_dry(0.0)
    big_dry, n_big = grid_dry(0.005)
    px = (10.0 / 320) ** 2
    assert all_dry == pytest.approx(500 * px, rel=0.02)
    assert big_dry == pytest.approx(400 * px, rel=0.02)
    assert n_all == n_big == 101  # detections are unaffected


# ---------------------------------------------------------------------------------- fast paths
def test_close_pairs_and_components_equal_scipy_kdtree_and_csgraph():
    """The numpy neighbour search and labelling give exactly scipy's pairs and component ids
    (the suspects' order and ids depend on that numbering), on clustered, tied and far points."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(0, 300))
        pts = rng.normal(size=(n, 2)) * float(rng.choice([0.5, 5.0, 40.0]))
        if trial % 3 == 0:
            pts = np.round(pts * 2) / 2  # duplicates and pairs at exactly the radius
        if trial % 5 == 0 and n > 2:
            pts[0] = (1e7, -3e6)  # a point far from the rest
        r = float(rng.choice([0.3, 0.5, 2.5]))
        if trial % 10 == 1:
            r = 1e-9 if trial % 20 == 1 else r  # bins beyond int64 keys: the one-axis binning
            pts[: n // 2] *= 1e10
        a, b = D.close_pairs(pts, r)
        assert (a < b).all()
        got = np.column_stack([a, b]).reshape(-1, 2)
        got = got[np.lexsort((got[:, 1], got[:, 0]))]
        ref = cKDTree(pts.reshape(-1, 2)).query_pairs(r, output_type="ndarray").reshape(-1, 2)
        ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
        assert np.array_equal(got, ref)
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
        assert np.array_equal(D.component_labels(n, a, b), connected_components(g, directed=False)[1])
    # non-finite points pair with nothing
    a, b = D.close_pairs(np.array([[0.0, 0.0], [np.nan, 0.0], [0.1, 0.0]]), 1.0)
    assert a.tolist() == [0] and b.tolist() == [2]


def test_aggregate_runs_without_importing_scipy():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, pandas as pd\n"
        "from tarspot import detect as D\n"
        "from tarspot.geo.earth import Origin\n"
        "n = 200; rng = np.random.default_rng(0)\n"
        "d = pd.DataFrame({c: rng.random(n) for c in D.DETECTION_COLUMNS})\n"
        "d['north_m'] *= 30; d['east_m'] *= 30; d['frame_index'] = np.arange(n) // 4\n"
        "s = D.aggregate(d, origin=Origin(40.0, -88.0, 200.0, 'wgs84'))\n"
        "assert len(s) > 1\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_components_equal_opencv_full_frame_labelling():
    """16-bit labels of the rows holding pixels only: OpenCV's stats, centroids and label order
    of the whole frame, bit for bit (row gaps of every parity, blobs at the edges, overflow)."""
    import cv2

    rng = np.random.default_rng(3)
    masks = [cv2.dilate((rng.random((360, 640)) < 0.02).astype(np.uint8), np.ones((2, 2), np.uint8))]
    dots = np.zeros((720, 1280), np.uint8)
    dots[::2, ::2] = 1  # 230,400 blobs: more than 16-bit labels hold
    masks.append(dots)
    for t in range(300):
        H, W = (720, 1280) if t % 25 == 0 else (int(rng.integers(1, 120)), int(rng.integers(1, 160)))
        m = np.zeros((H, W), np.uint8)
        for _ in range(int(rng.integers(0, 25))):
            y, x = int(rng.integers(0, H)), int(rng.integers(0, W))
            h, w = int(rng.integers(1, 10)), int(rng.integers(1, 10))
            if t % 3 == 0:
                m[y:y + h, x:x + w] = 1
            elif t % 3 == 1:
                cv2.ellipse(m, (x, y), (w, h), float(rng.uniform(0, 180)), 0, 360, 1, -1)
            else:
                m[y:y + h, x:x + w] = rng.random(m[y:y + h, x:x + w].shape) < 0.5
        masks.append(m)
    threads = cv2.getNumThreads()
    try:
        for n_threads in (1, 2):
            cv2.setNumThreads(n_threads)
            for m in masks:
                stats, cents = D._components(m)
                _, _, ref_stats, ref_cents = cv2.connectedComponentsWithStats(m, connectivity=8)
                assert np.array_equal(stats, ref_stats[1:]) and np.array_equal(cents, ref_cents[1:])
    finally:
        cv2.setNumThreads(threads)
    det = D.detect_frame(dots.astype(bool), pose(), PinholeCam(width=1280, height=720, fx=640, fy=640,
                                                              cx=640, cy=360),
                         origin=ORIGIN, min_area_px=1, project=pinhole_to_ground)
    assert len(det) == 230_400 and det["area_px"].eq(1).all()


def test_block_means_and_cell_sums_equal_direct_computation():
    rng = np.random.default_rng(5)
    for H, W, step in ((720, 1280, 12), (37, 53, 8), (8, 8, 8), (100, 7, 8)):
        m = (rng.random((H, W)) < 0.3).astype(np.uint8)
        nv, nu = -(-H // step), -(-W // step)
        ref = np.array([[m[i * step:(i + 1) * step, j * step:(j + 1) * step].mean() for j in range(nu)]
                        for i in range(nv)])
        assert np.array_equal(D._block_means(m, step, nv, nu), ref)
    # the per-frame cell table: pandas' group-by of the blocks (compensated sums) on a tilted view
    cam = PinholeCam(width=640, height=360, fx=320, fy=320, cx=320, cy=180)
    m = rng.random((360, 640)) < 0.2
    p = pose(roll_rad=0.2, pitch_rad=-0.1, yaw_rad=0.7, north_m=-3.3, east_m=12.1)
    g = D.GridSpec(cell_m=2.0, azimuth_rad=0.4)
    cells = D.frame_cell_coverage(m, p, cam, g, step_px=8, project=pinhole_to_ground)
    us, vs = np.arange(0, 641, 8.0), np.arange(0, 361, 8.0)
    uu, vv = np.meshgrid(us, vs)
    dn, de, ok = pinhole_to_ground(cam, uu.ravel(), vv.ravel(), roll_rad=0.2, pitch_rad=-0.1,
                                   yaw_rad=0.7, height_m=p.height_m)
    assert np.asarray(ok).all()
    dn, de = np.asarray(dn).reshape(uu.shape), np.asarray(de).reshape(uu.shape)
    area = 0.5 * np.abs((dn[:-1, :-1] - dn[1:, 1:]) * (de[:-1, 1:] - de[1:, :-1])
                        - (dn[:-1, 1:] - dn[1:, :-1]) * (de[:-1, :-1] - de[1:, 1:]))
    cn = p.north_m + (dn[:-1, :-1] + dn[:-1, 1:] + dn[1:, 1:] + dn[1:, :-1]) / 4
    ce = p.east_m + (de[:-1, :-1] + de[:-1, 1:] + de[1:, 1:] + de[1:, :-1]) / 4
    ci, cj = g.cell_of(cn.ravel(), ce.ravel())
    frac = m.reshape(45, 8, 80, 8).mean(axis=(1, 3)).ravel()
    ref = (pd.DataFrame({"cell_i": ci, "cell_j": cj, "observed_m2": area.ravel(),
                         "dry_m2": area.ravel() * frac})
           .groupby(["cell_i", "cell_j"], as_index=False).sum())
    ref.insert(0, "frame_index", np.int64(7))
    assert len(ref) > 10
    pd.testing.assert_frame_equal(cells, ref, check_exact=True)
