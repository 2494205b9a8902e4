"""Seed 001's landmarks (interest points, Zahn MST clusters, local affine frames, verification):
unit behaviour, and measured on real images with ground truth."""

import csv
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from landmarks import (
    LocationDecisionParams,
    MatchResult,
    Region,
    decide_location,
    detect_regions,
    extract_patches,
    verify_match,
)
from landmarks.affine_frame import normalize
from landmarks.interest_points import InterestPointParams, cornerness_variation, interest_points
from landmarks.mst_clustering import ZahnParams, mst_clusters
from landmarks.patch_descriptor import describe_patch

ROOT = Path(__file__).resolve().parents[1]
PATCH_CORNERS = np.array([[0, 0], [59, 0], [59, 59], [0, 59]], float)


def test_ellipse_of_known_axes_normalizes_to_a_circle():
    img = np.zeros((200, 200), np.uint8)
    cv2.ellipse(img, (100, 90), (40, 16), 30, 0, 360, 255, -1)
    a, b, t = 40.0, 16.0, np.radians(30)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    shape = R @ np.diag([a**2, b**2]) @ R.T
    patch = normalize(img, Region(np.array([100.0, 90.0]), shape, np.sqrt(a * b), 1.0, "test")).pixels
    mask = (patch > 127).astype(np.float64)
    ys, xs = np.nonzero(mask)
    cov = np.cov(np.stack([xs, ys]))
    ev = np.linalg.eigvalsh(cov)
    assert ev[1] / ev[0] < 1.05  # round ...
    assert mask.sum() == pytest.approx(np.pi * 30**2, rel=0.03)  # ... and the inscribed circle
    assert np.mean([xs.mean(), ys.mean()]) == pytest.approx(29.5, abs=0.3)


def test_gradient_orientation_frame_is_rotation_invariant():
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (200, 200)).astype(np.float32), (0, 0), 2.0)
    img[:, 100:] += 60.0  # a step edge gives the patch one dominant gradient orientation
    centre = np.array([100.0, 100.0])
    rot = cv2.getRotationMatrix2D((100, 100), 40, 1.0)
    turned = cv2.warpAffine(img, rot, (200, 200), flags=cv2.INTER_LINEAR)
    region = Region(centre, np.eye(2) * 40.0**2, 40.0, 1.0, "test")
    a = normalize(img, region, orientation="gradient").pixels
    b = normalize(turned, region, orientation="gradient").pixels
    ncc = np.corrcoef(a[10:50, 10:50].ravel(), b[10:50, 10:50].ravel())[0, 1]
    assert ncc > 0.9
    with pytest.raises(ValueError, match="orientation"):
        normalize(img, region, orientation="north")


def test_affine_warp_is_matched_and_its_map_recovered():
    rng = np.random.default_rng(5)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
    A = np.array([[0.55, 0.08, 120], [-0.05, 0.48, 70], [0, 0, 1.0]])  # scale, shear, rotation
    patch = cv2.warpAffine(img, A[:2], (60, 60), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    start = A @ np.array([[1.04, 0.0, -2.0], [0.03, 0.97, 2.5], [0, 0, 1]])  # a wrong first frame
    res = verify_match(patch, img, start)
    assert res.verified and res.num_points >= 15 and res.mean_ncc > 0.95
    mapped = cv2.perspectiveTransform(PATCH_CORNERS.reshape(-1, 1, 2), res.homography).reshape(-1, 2)
    truth = PATCH_CORNERS @ A[:2, :2].T + A[:2, 2]
    assert np.abs(mapped - truth).max() < 0.5  # pixels in the image
    assert res.displacement < 0.5 * res.num_points


def test_mst_clustering_separates_distant_blobs_and_keeps_one_whole():
    rng = np.random.default_rng(1)
    blob = rng.normal(size=(200, 2)) * 3.0
    two = np.vstack([blob, blob + np.array([60.0, 0.0])])
    clusters = mst_clusters(two, ZahnParams())
    assert sorted(len(c) for c in clusters) == [200, 200]
    assert {frozenset(c) for c in clusters} == {frozenset(range(200)), frozenset(range(200, 400))}
    assert [len(c) for c in mst_clusters(blob, ZahnParams())] == [200]
    assert mst_clusters(blob[:5], ZahnParams(min_cluster_size=8)) == []


def test_mst_clusters_do_not_depend_on_the_order_of_the_points():
    # Interest points lie on the pixel grid: many kNN distances and tree edges are equally long,
    # and the clusters must not follow the order the points come in (nor the sort's SIMD path).
    img = cv2.imread(str(shared_dataset("corridor-dev") / "ref" / "0000010.jpg"), cv2.IMREAD_GRAYSCALE)
    pts = interest_points(img)
    as_sets = lambda p, cs: {frozenset(map(tuple, p[c])) for c in cs}  # noqa: E731
    reference = as_sets(pts, mst_clusters(pts))
    assert len(reference) > 10
    rng = np.random.default_rng(0)
    for _ in range(3):
        shuffled = pts[rng.permutation(len(pts))]
        assert as_sets(shuffled, mst_clusters(shuffled)) == reference


def _scipy_zahn_clusters(points: np.ndarray, params: ZahnParams) -> list[np.ndarray]:
    """The clusters by scipy's spanning tree and components: edges weighted by their rank in
    (length, lower node, higher node) order, so the forest is unique and has the tie rule."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

    from landmarks.mst_kernel import nearest_neighbours

    canonical = np.lexsort(points.T[::-1])
    points, n, k = points[canonical], len(points), params.knn
    dist, nbr = nearest_neighbours(points, k)
    rows = np.repeat(np.arange(n), k)
    lo, hi = np.minimum(rows, nbr.ravel()), np.maximum(rows, nbr.ravel())
    edge, first = np.unique(lo * n + hi, return_index=True)
    length = dist.ravel()[first]
    by_length = np.lexsort((edge, length))
    rank = np.empty(len(edge))
    rank[by_length] = np.arange(1, len(edge) + 1)
    mst = minimum_spanning_tree(coo_matrix((rank, (edge // n, edge % n)), shape=(n, n))).tocoo()
    threshold = params.inconsistency_factor * dist.mean(axis=1)
    keep = length[by_length[mst.data.astype(int) - 1]] <= np.maximum(threshold[mst.row], threshold[mst.col])
    forest = coo_matrix((np.ones(keep.sum()), (mst.row[keep], mst.col[keep])), shape=(n, n))
    _, labels = connected_components(forest, directed=False)
    order = np.argsort(labels, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)
    return [canonical[c] for c in groups if len(c) >= params.min_cluster_size]


def _pixel_points(rng: np.random.Generator, span: int, fewest: int, most: int, jitter: float) -> np.ndarray:
    """Distinct points of a ``span`` x ``span`` pixel grid (many equal distances), moved by up to
    ``jitter`` pixels."""
    pts = np.unique(rng.integers(0, span, size=(rng.integers(fewest, most), 2)), axis=0).astype(float)
    return pts + jitter * rng.random(pts.shape)


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_mst_clusters_are_kruskals_forest_as_scipy_builds_it(jitter):
    # The compiled Kruskal must give scipy's minimum spanning forest and components exactly,
    # ties included: grid points (many equal lengths) and points off the grid.
    rng = np.random.default_rng(7)
    for trial in range(40):
        pts = _pixel_points(rng, 50, 20, 900, jitter)
        params = ZahnParams(knn=int(rng.integers(3, 12)), inconsistency_factor=float(rng.uniform(0.8, 1.5)))
        got, want = mst_clusters(pts, params), _scipy_zahn_clusters(pts, params)
        assert len(got) == len(want), trial
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_nearest_neighbours_are_exact_with_ties_in_index_order(jitter):
    from scipy.spatial.distance import cdist

    from landmarks.mst_kernel import nearest_neighbours

    rng = np.random.default_rng(11)
    for trial in range(30):
        pts = _pixel_points(rng, 40, 12, 600, jitter)
        if trial % 3 == 0:
            pts[: len(pts) // 2] *= 8.0  # a sparse part beside a dense one: rings of other sizes
        k = int(rng.integers(1, 11))
        d2 = cdist(pts, pts, "sqeuclidean")
        np.fill_diagonal(d2, np.inf)
        idx = np.broadcast_to(np.arange(len(pts)), d2.shape)
        want = np.lexsort((idx, d2), axis=1)[:, :k]  # by distance, then by index
        dist, nbr = nearest_neighbours(pts, k)
        np.testing.assert_array_equal(nbr, want)
        np.testing.assert_allclose(dist, np.sqrt(np.take_along_axis(d2, want, axis=1)), rtol=1e-12)


def test_pixel_grid_neighbours_are_exact_in_any_order_and_leave_the_rest_to_the_buckets():
    from scipy.spatial.distance import cdist

    from landmarks.mst_kernel import _pixel_neighbours

    rng = np.random.default_rng(5)
    pts = _pixel_points(rng, 60, 700, 701, 0.0)
    pts = np.vstack([pts, [[400.0, 400.0]]])[rng.permutation(len(pts) + 1)]  # shuffled, one far away
    k = 6
    dist, nbr = np.zeros((len(pts), k)), np.zeros((len(pts), k), np.int64)
    todo = _pixel_neighbours(pts, k, dist, nbr)
    far = int(np.flatnonzero(pts[:, 0] == 400.0)[0])
    assert todo[far] and todo.sum() < 5  # the isolated point is left to the bucket grid
    d2 = cdist(pts, pts, "sqeuclidean")
    np.fill_diagonal(d2, np.inf)
    want = np.lexsort((np.broadcast_to(np.arange(len(pts)), d2.shape), d2), axis=1)[:, :k]
    np.testing.assert_array_equal(nbr[~todo], want[~todo])
    np.testing.assert_allclose(dist[~todo], np.sqrt(np.take_along_axis(d2, want, axis=1)[~todo]), rtol=1e-15)
    # off the grid, or two points on one pixel: nothing is searched here
    assert _pixel_neighbours(pts + 0.5 * (np.arange(len(pts)) == 0)[:, None], k, dist, nbr).all()
    twice = np.vstack([pts, pts[:1]])
    assert _pixel_neighbours(twice, k, np.zeros((len(twice), k)), np.zeros((len(twice), k), np.int64)).all()


def test_grid_points_far_apart_keep_their_clusters():
    # squared lengths past an int64's share of the edge key take the rank path, not an overflow
    grid = np.array([(x, y) for x in range(10) for y in range(10)], float)
    far = np.vstack([grid, [[4e9, 0.0], [4e9 + 1, 0.0]]])
    sizes = sorted(len(c) for c in mst_clusters(far, ZahnParams(knn=3, min_cluster_size=2)))
    assert sizes == [2, 100]


def test_the_nth_largest_cornerness_is_exact_whatever_the_sample():
    from landmarks.interest_points import _nth_largest

    rng = np.random.default_rng(3)
    ramp = np.zeros(50_000, np.float32)
    ramp[-600:] = np.arange(600)  # the largest all in one place: a 1-in-16 sample holds few of them
    flat = np.where(rng.random(200_000) < 0.06, rng.random(200_000), 0.0)  # mostly 0, as upsampled images
    cases = [rng.random(307_200).astype(np.float32), np.round(rng.random(100_000), 2), ramp, flat, -flat]
    for values in cases:
        for n in (1, 7, 500, 3000, 12_000, 15_000):
            assert _nth_largest(values, n) == np.partition(values, len(values) - n)[len(values) - n], n


def test_interest_points_break_ties_in_raster_order():
    img = np.full((60, 80), 100, np.uint8)
    img[20:40:4, 20:60:4] = 200  # 50 identical dots: many pixels share each cornerness value
    params = InterestPointParams(num_points=round(40 * 320 * 240 / img.size))
    pts = interest_points(img, params)
    v = cornerness_variation(img, params)
    v[:4], v[-4:], v[:, :4], v[:, -4:] = 0, 0, 0, 0
    best = np.sort(np.argsort(-v.ravel(), kind="stable")[:40])
    assert len(pts) == 40
    np.testing.assert_array_equal(pts, np.stack(np.unravel_index(best, v.shape)[::-1], axis=1))


def test_mst_laf_regions_are_the_same_without_avx512():
    # numpy's sorts take an AVX-512 path where the CPU has it and order ties differently there;
    # the regions once changed with the CPU.  Compare with a run that has AVX-512 switched off.
    from numpy._core._multiarray_umath import __cpu_features__

    if not __cpu_features__.get("AVX512_SKX"):
        pytest.skip("this CPU has no AVX-512: there is no second SIMD path to compare with")
    import subprocess
    import sys

    images = sorted((shared_dataset("corridor-dev") / "query").glob("*.jpg"))[:6]
    script = (
        "import sys, cv2, numpy as np\n"
        "from landmarks import detect_regions\n"
        "for f in sys.argv[1:]:\n"
        "    r = detect_regions(cv2.imread(f, cv2.IMREAD_GRAYSCALE), 'mst-laf')\n"
        "    print(np.array([[*x.center, x.scale, *x.shape.ravel()] for x in r]).tobytes().hex())\n"
    )
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR",
               OPENCV_CPU_DISABLE="AVX512-SKX,AVX512-CLX", OPENBLAS_CORETYPE="Haswell")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", script, *map(str, images)], env=env, cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    for f, hexed in zip(images, out, strict=True):
        r = detect_regions(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), "mst-laf")
        here = np.array([[*x.center, x.scale, *x.shape.ravel()] for x in r])
        assert here.tobytes().hex() == hexed, f.name


def test_interest_points_sit_on_corners_not_on_flat_or_edges():
    img = np.full((120, 160), 100, np.uint8)
    img[40:80, 50:110] = 200  # a bright rectangle: 4 corners, 4 edges
    pts = interest_points(img)
    corners = np.array([[50, 40], [109, 40], [50, 79], [109, 79]], float)
    d = np.linalg.norm(pts[:, None] - corners[None], axis=2).min(axis=1)
    assert len(pts) > 0 and np.median(d) < 6.0
    assert len(interest_points(np.full((120, 160), 100, np.uint8))) == 0


def test_location_decision_counts_regions_then_correlation():
    def m(n, ncc, ok=True):
        return MatchResult(ok, np.eye(3), 1.0, n, ncc)

    d = decide_location({"A": [m(10, 0.9), m(8, 0.92)], "B": [m(12, 0.95)], "C": [m(9, 0.99, ok=False)]})
    assert d.place == "A" and d.recognized and d.num_regions == 2
    assert [r[0] for r in d.ranking] == ["A", "B"]
    tie = decide_location({"A": [m(10, 0.90), m(10, 0.90)], "B": [m(10, 0.905), m(10, 0.905)]})
    assert not tie.recognized  # as many regions and nearly the same correlation: ambiguous
    weak = decide_location({"A": [m(10, 0.9)]}, LocationDecisionParams(min_regions=2))
    assert weak.place == "A" and not weak.recognized
    assert decide_location({}).place is None


# ------------------------------------------------------------------------ real images


def _describe(img):
    regions = detect_regions(img)
    patches = extract_patches(img, regions)
    return regions, patches, np.stack([describe_patch(p.pixels) for p in patches])


def _count_verified(a, b, image_b, min_similarity=0.7):
    ra, pa, da = a
    _, pb, db = b
    sim = da @ db.T
    n = 0
    for i in range(len(ra)):
        for j in np.argsort(-sim[i])[:2]:
            if (
                sim[i, j] >= min_similarity
                and verify_match(pa[i].pixels, image_b, pb[j].image_T_patch).verified
            ):
                n += 1
                break
    return n


def hpatches_figures(root, width=240):
    """Per pair (1, k): share of regions verified, corner errors of the refined patch maps, and
    the false accepts when regions are paired with ones far from their true location."""

    def load(k):
        img = cv2.imread(str(root / f"{k}.png"), cv2.IMREAD_GRAYSCALE)
        s = width / img.shape[1]
        return cv2.resize(img, (width, round(img.shape[0] * s)), interpolation=cv2.INTER_AREA), s

    img1, s = load(1)
    S = np.diag([s, s, 1.0])
    r1, p1, d1 = _describe(img1)
    rng = np.random.default_rng(0)
    rows = []
    for k in range(2, 7):
        img2, _ = load(k)
        H = S @ np.loadtxt(root / f"H_1_{k}") @ np.linalg.inv(S)
        r2, p2, d2 = _describe(img2)
        sim = d1 @ d2.T
        mapped = cv2.perspectiveTransform(np.array([r.center for r in r1]).reshape(-1, 1, 2), H).reshape(
            -1, 2
        )
        dist = np.linalg.norm(mapped[:, None] - np.array([r.center for r in r2])[None], axis=2)
        errors, false_accepts, shuffled = [], 0, 0
        for i in range(len(r1)):
            for j in np.argsort(-sim[i])[:3]:
                if sim[i, j] < 0.5:
                    continue
                res = verify_match(p1[i].pixels, img2, p2[j].image_T_patch)
                if res.verified:
                    truth = cv2.perspectiveTransform(p1[i].to_image(PATCH_CORNERS).reshape(-1, 1, 2), H)
                    est = cv2.perspectiveTransform(PATCH_CORNERS.reshape(-1, 1, 2), res.homography)
                    errors.append(float(np.linalg.norm((truth - est).reshape(-1, 2), axis=1).max()))
                    break
            far = np.flatnonzero(dist[i] > 3 * r1[i].scale)
            if len(far):
                shuffled += 1
                j = int(rng.choice(far))
                false_accepts += verify_match(p1[i].pixels, img2, p2[j].image_T_patch).verified
        rows.append(
            {
                "k": k,
                "regions": len(r1),
                "verified": len(errors),
                "errors": errors,
                "false_accepts": false_accepts,
                "shuffled": shuffled,
            }
        )
    return rows


def test_hpatches_verified_matches_are_accurate_and_wrong_pairings_rejected():
    rows = hpatches_figures(shared_dataset("hpatches-v-churchill"))
    errors = np.concatenate([r["errors"] for r in rows])
    verified = sum(r["verified"] for r in rows)
    regions = sum(r["regions"] for r in rows)
    # Measured 2026-12-13 at 240 px width: 18 of 120 regions verified (15 %); worst patch-corner
    # error of the refined map median 0.76 px, 90th percentile 3.3 px; 0 of 120 shuffled pairings
    # accepted.  Floors: two thirds of the share, twice the median error.
    assert verified / regions >= 0.10
    assert np.median(errors) <= 1.5
    assert sum(r["false_accepts"] for r in rows) == 0


def test_euroc_neighbouring_frames_match():
    root = shared_dataset("euroc-v1-01-start") / "mav0" / "cam0" / "data"
    files = sorted(root.glob("*.png"))
    imgs = [
        cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (376, 240), interpolation=cv2.INTER_AREA)
        for f in files[:40:4]
    ]
    feats = [_describe(im) for im in imgs]
    counts = [_count_verified(feats[i], feats[i + 1], imgs[i + 1]) for i in range(len(imgs) - 1)]
    # Measured: 5-15 verified regions between frames 0.2 s apart (about 19 regions per frame).
    assert min(counts) >= 3 and np.mean(counts) >= 6


def test_corridor_neighbours_match_and_far_places_do_not():
    root = shared_dataset("corridor-dev")
    up = lambda p: cv2.resize(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), (320, 240))  # noqa: E731
    refs = sorted((root / "ref").glob("*.jpg"))
    queries = sorted((root / "query").glob("*.jpg"))
    gt = {
        int(r["query"]): [int(v) for v in r["matching_refs"].split()]
        for r in csv.DictReader(open(root / "ground_truth.csv"))
    }
    R = [up(p) for p in refs]
    FR = [_describe(im) for im in R]
    neighbours = [_count_verified(FR[i], FR[i + 1], R[i + 1]) for i in range(0, len(R) - 1, 3)]
    rng = np.random.default_rng(0)
    far = []
    for q in range(0, len(queries), 3):
        img = up(queries[q])
        r = int(rng.choice([r for r in range(len(R)) if min(abs(r - g) for g in gt[q]) > 10]))
        far.append(_count_verified(_describe(img), FR[r], R[r]))
    # Measured: every neighbouring pair of reference frames has 1-8 verified regions; no query
    # frame verifies a region against a reference frame more than 10 frames from its place.
    assert sum(n >= 1 for n in neighbours) >= 0.9 * len(neighbours)
    assert sum(n >= 1 for n in far) <= 1
