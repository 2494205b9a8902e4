"""Seed 000's landmarks (Kadir–Brady regions, Gabor features, distinctiveness, reliability,
minimum-distance classification): unit behaviour, and measured on real images with ground truth.

The figures quoted in the comments are those of docs/results/seed000.md (measured 2026-12-13); the
floors sit below them with the margin explained next to each.
"""

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

import landmarks
from landmarks import classify, gabor, kadir_brady
from landmarks.analysis import distinctiveness, reliability
from landmarks.analysis import region_metrics as rm
from landmarks.types import Region

# --------------------------------------------------------------------------- entropy, detector


def test_entropy_of_uniform_patch_is_zero_and_of_two_levels_one_bit():
    flat = np.full((60, 60), 77, np.uint8)
    assert np.allclose(kadir_brady.local_entropy(flat, 20), 0.0, atol=1e-12)
    yy, xx = np.mgrid[:60, :60]
    checker = np.where((xx + yy) % 2 == 0, 30, 220).astype(np.uint8)  # two grey levels, half each
    h = kadir_brady.local_entropy(checker, 20)
    # the digital disc holds a few pixels more of one level (measured 0.99978 bits)
    assert h.shape == (60 - 20, 60 - 20) and np.allclose(h, 1.0, atol=1e-3)
    quarters = np.zeros((60, 60), np.uint8)
    quarters[:, 30:] = 255
    step = kadir_brady.local_entropy(quarters, 20)  # a window centred on the edge sees both levels
    assert step[:, 30 - 10] == pytest.approx(1.0, abs=0.01) and step[:, 0].max() < 1e-12


def test_circular_windows_have_the_disc_area():
    for d in (20, 26, 32, 38, 44):
        rects = kadir_brady.disc_rectangles(d)
        counts, areas, _ = kadir_brady.window_histograms(np.zeros((64, 64), np.uint8), (d,))
        # measured: 285 px for d = 20 (-9 %: whole-pixel steps), within 3 % from d = 26 on
        assert areas[0] == pytest.approx(np.pi * d * d / 4, rel=0.1 if d == 20 else 0.03)
        assert np.all(counts[0].sum(axis=-1) == areas[0])  # every pixel counted once
        assert [a for a, _ in rects] == sorted((a for a, _ in rects), reverse=True)


def test_textured_blob_is_found_at_its_place_and_size_in_full_resolution_coordinates():
    rng = np.random.default_rng(0)
    img = np.full((240, 320), 128, np.uint8)
    yy, xx = np.mgrid[:240, :320]
    blob = (xx - 150) ** 2 + (yy - 110) ** 2 <= 16**2
    img[blob] = rng.integers(0, 256, blob.sum())
    best = kadir_brady.detect(img)[0]
    # measured: (146.8, 106.7), radius 13.6 -- the inter-scale weight favours windows that
    # straddle the blob's rim a little, as Kadir and Brady's saliency does
    assert np.linalg.norm(best.center - [150, 110]) < 6 and 11 <= best.scale <= 19
    doubled = cv2.resize(img, (640, 480), interpolation=cv2.INTER_NEAREST)
    big = landmarks.detect_regions(doubled, "kadir-brady")
    assert np.linalg.norm(big[0].center - 2 * best.center - 0.5) < 3  # detected at 320x240, given at 640x480
    assert big[0].scale == pytest.approx(2 * best.scale, rel=0.15) and big[0].detector == "kadir-brady"
    assert kadir_brady.detect(np.full((240, 320), 9, np.uint8)) == []


def test_bad_images_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="uint8"):
        kadir_brady.detect(np.zeros((240, 320), np.float32))
    with pytest.raises(ValueError, match="shape"):
        landmarks.detect_regions(np.zeros(100, np.uint8), "kadir-brady")
    with pytest.raises(ValueError, match="smaller than the largest window"):
        kadir_brady.detect(np.zeros((30, 30), np.uint8))
    with pytest.raises(ValueError, match="unknown detector"):
        landmarks.detect_regions(np.zeros((50, 50), np.uint8), "sift")


# --------------------------------------------------------------------------- Gabor


def grating(freq, theta, size=32):
    yy, xx = np.mgrid[:size, :size]
    return 128 + 100 * np.cos(2 * np.pi * freq * (xx * np.cos(theta) + yy * np.sin(theta)))


def test_gabor_response_peaks_at_the_filter_of_the_gratings_scale_and_orientation():
    p = gabor.GaborParams()
    a = (p.upper_frequency / p.lower_frequency) ** (1 / (p.scales - 1))
    for m in range(p.scales):
        for n in range(p.orientations):
            f = gabor.describe_patches(grating(p.upper_frequency / a**m, n * np.pi / p.orientations), p)
            mu = f.reshape(p.scales, p.orientations, 2)[..., 0]
            assert np.unravel_index(np.argmax(mu), mu.shape) == (m, n)
    assert gabor.describe_patches(np.full((32, 32), 90.0)).max() < 1e-3  # no DC response


def test_reduced_grids_agree_with_the_full_bank():
    rng = np.random.default_rng(3)
    noise = rng.uniform(0, 255, (3, 32, 32)).astype(np.float32)
    x = np.stack([cv2.GaussianBlur(n, (0, 0), s) for n, s in zip(noise, (0.7, 1.5, 3), strict=True)])
    bank = gabor.gabor_bank().reshape(-1, 32, 32)
    mag = np.abs(np.fft.ifft2(np.fft.fft2(x)[:, None] * bank[None])).reshape(3, 24, -1)
    yy, xx = np.mgrid[:32, :32]
    disc = ((xx - 15.5) ** 2 + (yy - 15.5) ** 2 <= 16**2).ravel()
    full = np.stack([mag[..., disc].mean(-1), mag[..., disc].std(-1)], -1).reshape(3, -1)
    fast = gabor.describe_patches(x)
    # relative to each component's typical size: exact at the finest scale, within 5 % elsewhere
    err = np.abs(fast - full) / np.abs(full).mean(axis=0)
    assert err[:, :12].max() < 1e-4 and err.max() < 0.05


def test_gabor_distance_is_symmetric_zero_on_self_and_reproducible_after_storage():
    rng = np.random.default_rng(1)
    ref = rng.gamma(2.0, 3.0, (40, 48))
    alphas = gabor.fit_alphas(ref)
    assert np.allclose(alphas, ref.std(axis=0))
    d = gabor.gabor_distance(ref, ref, alphas)
    assert np.allclose(d, d.T) and np.allclose(np.diag(d), 0.0) and d[~np.eye(40, dtype=bool)].min() > 0
    # one component changed by one alpha moves the distance by exactly 1
    moved = ref[0].copy()
    moved[5] += alphas[5]
    assert gabor.gabor_distance(ref[0], moved, alphas)[0, 0] == pytest.approx(1.0)
    stored = gabor.alphas_from_bytes(gabor.alphas_to_bytes(alphas))
    assert np.array_equal(gabor.gabor_distance(ref, ref[:5], stored), d[:, :5])


def test_bad_reference_sets_and_alphas_are_refused():
    with pytest.raises(ValueError, match="at least 2"):
        gabor.fit_alphas(np.zeros((0, 48)))
    with pytest.raises(ValueError, match="at least 2"):
        gabor.fit_alphas(np.ones((1, 48)))
    with pytest.raises(ValueError, match="no spread"):
        gabor.fit_alphas(np.ones((5, 48)))
    with pytest.raises(ValueError, match=r"\(n, d\)"):
        gabor.fit_alphas(np.ones(48))
    with pytest.raises(ValueError, match="shape"):
        gabor.gabor_distance(np.ones((2, 48)), np.ones((3, 48)), np.ones(24))
    with pytest.raises(ValueError, match="positive"):
        gabor.gabor_distance(np.ones((2, 48)), np.ones((3, 48)), np.zeros(48))
    with pytest.raises(ValueError, match="square patches"):
        gabor.describe_patches(np.zeros((2, 32, 16)))
    with pytest.raises(ValueError, match="unknown descriptor"):
        landmarks.describe_regions(np.zeros((50, 50), np.uint8), [], "surf")


# --------------------------------------------------------------------------- selection, classification


def test_twins_are_dropped_and_distinct_regions_kept():
    rng = np.random.default_rng(2)
    desc = rng.normal(10, 2, (6, 48))
    desc[3] = desc[1] + rng.normal(0, 0.05, 48)  # a look-alike of region 1
    alphas = np.full(48, 2.0)
    assert list(distinctiveness.twin_mask(desc, alphas)) == [False, True, False, True, False, False]
    assert list(distinctiveness.distinctive_indices(desc, alphas)) == [0, 2, 4, 5]
    assert np.isinf(distinctiveness.nearest_other_distance(desc[:1], alphas)).all()
    assert distinctiveness.threshold_from_matches([3.0, 19.98, 7.0]) == 19.98
    with pytest.raises(ValueError, match="at least one"):
        distinctiveness.threshold_from_matches([])


def test_reliable_landmarks_are_seen_in_three_consecutive_views():
    rng = np.random.default_rng(4)
    base = rng.normal(10, 2, (4, 48))
    alphas = np.full(48, 2.0)
    seen = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [0, 3]]  # regions present in views 0..3
    desc = [base[v] + rng.normal(0, 0.05, (len(v), 48)) for v in seen]
    tracks = reliability.reliable_tracks(desc, alphas)
    found = {(seen[t.start][t.regions[0]], len(t.regions)) for t in tracks}
    # region 0: all 4 views; region 3: views 1-3; region 1 (views 0-1) and 2 (0 and 2) are not
    assert found == {(0, 4), (3, 3)}
    assert all(d < 20 for t in tracks for d in t.distances)


def test_trifocal_hook_is_called_per_view_triple_and_cuts_tracks():
    rng = np.random.default_rng(5)
    base = rng.normal(10, 2, (3, 48))
    desc = [base + rng.normal(0, 0.05, (3, 48)) for _ in range(4)]
    calls = []

    def check(first_view, regions):
        calls.append((first_view, regions.tolist()))
        return ~((first_view == 1) & (regions[:, 0] == 0))  # region 0 fails the triple of views 1-3

    tracks = reliability.reliable_tracks(desc, np.full(48, 2.0), trifocal_check=check)
    assert calls == [(0, [[0, 0, 0], [1, 1, 1], [2, 2, 2]]), (1, [[0, 0, 0], [1, 1, 1], [2, 2, 2]])]
    spans = sorted((t.regions[0], t.start, len(t.regions)) for t in tracks)
    assert spans == [(0, 0, 3), (1, 0, 4), (2, 0, 4)]  # region 0 cut to views 0-2
    strict = reliability.ReliabilityParams(min_views=4)
    assert len(reliability.reliable_tracks(desc, np.full(48, 2.0), strict, trifocal_check=check)) == 2
    with pytest.raises(ValueError, match="shape"):
        reliability.reliable_tracks(desc, np.full(48, 2.0), trifocal_check=lambda v, r: np.ones(1, bool))


def test_minimum_distance_classification_uses_each_landmarks_best_view():
    rng = np.random.default_rng(6)
    rows = rng.normal(10, 2, (5, 48))
    owner = np.array([0, 0, 1, 2, 2])  # landmarks 0 and 2 were learned from two views
    alphas = np.full(48, 2.0)
    query = np.stack([rows[4] + 0.01, rows[1] + 0.02, rng.normal(10, 2, 48) + 50])
    found = classify.classify(query, rows, owner, alphas, classify.ClassifyParams(max_distance=30.0))
    assert [(c.query, c.landmark, c.row) for c in found] == [(0, 2, 4), (1, 0, 1)]  # query 2 unknown
    best = classify.best_match(query, rows, owner, alphas)
    assert (best.query, best.landmark, best.row) == (0, 2, 4) and best.distance == pytest.approx(0.24)
    d, _ = classify.landmark_distances(query, rows, owner, alphas)
    per_row = gabor.gabor_distance(query, rows, alphas)
    assert d.shape == (3, 3) and np.allclose(d, np.minimum.reduceat(per_row, [0, 2, 3], axis=1))
    unit = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    assert np.allclose(np.diag(classify.descriptor_distances(unit, unit, "patch")), 0.0)
    assert np.allclose(classify.descriptor_similarities(unit, unit, "patch"), unit @ unit.T)
    sim = classify.descriptor_similarities(rows, rows, "gabor", alphas)
    assert np.allclose(np.diag(sim), 1.0) and np.allclose(
        sim, 1 - gabor.gabor_distance(rows, rows, alphas) / 55.0
    )
    with pytest.raises(ValueError, match="alphas"):
        classify.descriptor_distances(rows, rows, "gabor")
    with pytest.raises(ValueError, match="unknown descriptor"):
        classify.descriptor_similarities(rows, rows, "surf")


def test_repeatability_rule_and_roc_auc_on_known_cases():
    def reg(x, y, r):
        return Region(np.array([x, y], float), np.eye(2) * r * r, r, 1.0, "test")

    H = np.array([[2.0, 0, 10], [0, 2.0, 20], [0, 0, 1]])  # zoom 2 and a shift
    a = [reg(50, 50, 10), reg(100, 80, 8), reg(150, 60, 6), reg(400, 10, 5)]  # the last leaves B
    b = [reg(110, 120, 20), reg(211, 181, 16), reg(310, 140, 12 * 1.35)]
    rep = rm.repeatability(a, b, H, (480, 640), max_distance=2.0)
    # region 0 exact, region 1 at 1.4 px, region 2 at the right place but radius ratio 1.35
    assert (rep.visible, rep.repeated, list(rep.matches)) == (3, 2, [0, 1, -1])
    assert rm.repeatability(a, b, H, (480, 640), max_distance=1.0).repeated == 1
    true, false = rm.homography_pairs(a, b, H, (480, 640), 2.0)
    assert true == [(0, 0), (1, 1)] and (0, 1) in false and (0, 0) not in false
    assert rm.roc_auc([1, 2], [3, 4]) == 1.0 and rm.roc_auc([3, 4], [1, 2]) == 0.0
    assert rm.roc_auc([1, 2], [1, 2]) == 0.5
    with pytest.raises(ValueError, match="positives and negatives"):
        rm.roc_auc([], [1.0])


def test_tracking_follows_a_shifted_texture():
    rng = np.random.default_rng(8)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0).astype(np.uint8)
    moved = np.roll(img, (3, 5), axis=(0, 1))  # 5 px right, 3 px down
    regions = [Region(np.array([160.0, 120.0]), np.eye(2) * 400, 20.0, 1.0, "test")]
    out, ok = rm.track_regions(img, moved, regions)
    assert (
        ok[0]
        and np.allclose(out[0].center, [165, 123], atol=0.2)
        and out[0].scale == pytest.approx(20, rel=0.02)
    )


# --------------------------------------------------------------------------- real images
# The protocols live in benchmarks/studies/bench_seed000.py, which prints the full tables of
# docs/results/seed000.md; the tests run the same functions on the same data and assert floors.

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "studies"))
import bench_seed000  # noqa: E402


@pytest.fixture(scope="module")
def churchill():
    return bench_seed000.churchill_figures(shared_dataset("hpatches-v-churchill"), tolerances=(6.0,))


def test_churchill_regions_repeat_under_the_true_homography(churchill):
    rep = [churchill["repeatability"][(k, 6.0)] for k in range(2, 7)]
    # Rule: a region of image 1 repeats in image k when some region of image k lies within 6 px
    # (480x640; 3 px of the 320x240-pixel coarse image the detector sees) of its centre mapped by
    # H_1_k and their radii differ by a ratio < 1.3.  Measured (k = 2..6): 4/19, 2/19, 1/20,
    # 10/20, 2/20 = 0.21, 0.11, 0.05, 0.50, 0.10.  Chance is about 1 % (20 regions x the area of a
    # 6 px disc / 480x640); the floor for k = 2 is the measured share less one binomial standard
    # deviation (0.09 for 19 regions): at least 2 of the 19.
    assert rep[0].visible >= 15 and rep[0].share >= 0.10
    assert rep[3].share >= 0.3  # the mildest view change (median scale 0.86)
    assert np.mean([r.share for r in rep]) >= 0.12


def test_churchill_gabor_distances_separate_true_correspondences(churchill):
    sep = churchill["separation"]
    det = rm.separation(sep.detected, sep.non_matches)
    carried = rm.separation(sep.carried, sep.non_matches)
    # Measured: repeated regions 22.4 mean (max 49.4, n = 19) against non-matches 55.1 mean (min
    # 19.0, n = 1823), AUC 0.97; image 1's regions carried by H into images 2-6 and described
    # there (the descriptor alone, strong perspective included): 29.2 mean, AUC 0.88.
    assert det.matches >= 12 and det.auc >= 0.9 and det.match_mean < 0.6 * det.non_match_mean
    assert carried.matches >= 80 and carried.auc >= 0.8


def test_euroc_followed_regions_keep_their_gabor_features():
    fig = bench_seed000.euroc_figures(shared_dataset("euroc-v1-01-start"))
    sep = fig["separation"]
    det = rm.separation(sep.detected, sep.non_matches)
    carried = rm.separation(sep.carried, sep.non_matches)
    # The clip is the hover before take-off: the ground truth moves 1.2 mm at most between
    # frames 0.2 s apart, so this measures sensor noise and re-detection, not viewpoint change.
    # Measured: 460 of 460 regions followed consistently with the ground truth, 339 re-detected;
    # detected pairs 5.1 mean (max 39.0), followed regions 0.9 mean, non-matches 56.5 mean (min
    # 13.0); AUC 0.998 and 1.000.
    assert fig["followed"] >= 0.9 * fig["offered"] and det.matches >= 0.6 * fig["followed"]
    assert det.auc >= 0.98 and carried.auc >= 0.99 and det.match_mean < 10


def test_corridor_distinctiveness_removes_look_alikes_more_often():
    fig = bench_seed000.corridor_figures(shared_dataset("corridor-dev"))
    share = {lab: t / n for lab, (n, t) in fig["counts"].items()}
    total = sum(t for _, t in fig["counts"].values()) / sum(n for n, _ in fig["counts"].values())
    # Measured on the 112 frames (320x240 from 160x120): 26 % of all regions removed; 35 % of
    # those on the fisheye rim (a ring of identical dark texture), 28 % on the green doors,
    # 23 % elsewhere.  Floors: the overall share stays within [0.15, 0.40] (the threshold's
    # calibration), and the rim -- the strongest look-alike class -- loses clearly more.
    assert 0.15 <= total <= 0.40
    assert share["rim"] >= 1.25 * share["other"] and share["door"] >= share["other"]


def test_corridor_localisation_needs_the_distinctiveness_filter():
    off, on = bench_seed000.corridor_localisation(shared_dataset("corridor-dev"), (0.0, 20.0))
    # Measured: 56 query frames; the best minimum-distance match lies at a true place for 8
    # without the filter (chance 0.15 x 56 = 8.4) and 14 with it (twin distance 20).  Floors: at
    # least 1.3x chance with the filter, and 3 more than without it.
    assert on["correct"] >= 1.3 * on["chance"] * on["queries"]
    assert on["correct"] >= off["correct"] + 3 and on["landmarks"] < off["landmarks"]


def test_euroc_kadir_brady_regions_pass_seed_001_verification():
    counts = bench_seed000.euroc_verification(shared_dataset("euroc-v1-01-start"))
    # Seed 001's protocol (test_seed001: mst-laf regions, 5-15 verified per pair): measured 14-18
    # (mean 16.3) of the 20 kadir-brady regions verified per pair of frames 0.2 s apart -- the
    # pipeline's NCC verification works on these regions (a hovering camera, see above).
    assert min(counts) >= 8 and np.mean(counts) >= 12
