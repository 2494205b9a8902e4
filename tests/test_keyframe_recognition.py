"""Keyframe retrieval with affine spatial verification (landmarks.recognition.spatial,
landmarks.recognition.keyframe)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from landmarks.recognition.keyframe import KeyframeRecognizer, KeyframeRecognizerConfig
from landmarks.recognition.spatial import affine_consistent, lowe_ratios, mutual_ratio_matches
from slam.evaluation.loops import list_images, load_image


def _unit(rows: np.ndarray) -> np.ndarray:
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def _frames(centres: np.ndarray, scale: float = 1.0) -> np.ndarray:
    f = np.tile(np.eye(3), (len(centres), 1, 1))
    f[:, :2, :2] *= scale
    f[:, :2, 2] = centres
    return f


def test_mutual_matches_recover_a_permutation_and_refuse_ambiguity():
    rng = np.random.default_rng(0)
    a = _unit(rng.random((30, 16)))
    perm = rng.permutation(30)
    b = _unit(a[perm] + 0.01 * rng.standard_normal((30, 16)))
    m = mutual_ratio_matches(a, b, ratio=0.9)
    assert len(m) == 30 and np.all(perm[m[:, 1]] == m[:, 0])
    # two copies of every row in b: each nearest neighbour has an equal second, the ratio fails
    twice = np.vstack([b, b])
    assert len(mutual_ratio_matches(a, twice, ratio=0.9)) == 0
    assert mutual_ratio_matches(a[:0], b).shape == (0, 2)


def test_lowe_ratio_is_the_distance_over_the_distinct_second_nearest():
    b = np.eye(4)  # unit rows, pairwise distance sqrt(2)
    centres = np.array([[0.0, 0], [1, 0], [50, 0], [100, 0]])
    a = _unit(np.array([[1.0, 0.2, 0.0, 0.0]]))  # nearest b[0], then b[1] (same spot), then b[2], b[3]
    d = np.linalg.norm(a[0] - b, axis=1)
    assert lowe_ratios(a, b, np.array([[0, 0]]))[0] == pytest.approx(d[0] / d[1])
    # b[1] sits within the distinct radius of b[0]: the same structure twice is no rival
    assert lowe_ratios(a, b, np.array([[0, 0]]), centres, 5.0)[0] == pytest.approx(d[0] / d[2])
    assert lowe_ratios(a, b[:1], np.array([[0, 0]]))[0] == 0.0  # no rival at all
    assert lowe_ratios(a, b, np.zeros((0, 2), int)).shape == (0,)
    # the same second neighbour as the matcher's ratio test
    m = mutual_ratio_matches(a, b, ratio=0.9, centres_b=centres, distinct_radius=5.0)
    assert m.tolist() == [[0, 0]] and d[0] / d[2] < 0.9
    # a twin: the same descriptor at two distinct places is no match, and its ratio is 1 (weight 0),
    # however the two functions' rounding falls
    twin = np.vstack([a, b[1], b[2], a])  # the copy 100 px away
    assert len(mutual_ratio_matches(a, twin, ratio=0.9, centres_b=centres, distinct_radius=5.0)) == 0
    assert lowe_ratios(a, twin, np.array([[0, 0]]), centres, 5.0)[0] == 1.0


def test_affine_consistency_keeps_the_true_matches_and_drops_the_rest():
    rng = np.random.default_rng(1)
    A = np.array([[1.2, 0.1, 15.0], [-0.05, 1.1, -8.0], [0, 0, 1]])  # a known image-to-image map
    ca = rng.uniform(0, 300, (40, 2))
    cb = ca @ A[:2, :2].T + A[:2, 2]
    fa = _frames(ca)
    fb = A @ fa  # each region's frame moves with the image
    wrong = rng.choice(40, 12, replace=False)
    cb_noisy = cb.copy()
    cb_noisy[wrong] = rng.uniform(0, 300, (12, 2))  # outliers: elsewhere, with their own frames
    fb_noisy = fb.copy()
    fb_noisy[wrong] = _frames(cb_noisy[wrong])
    matches = np.stack([np.arange(40), np.arange(40)], axis=1)
    ok = affine_consistent(ca, fa, cb_noisy, fb_noisy, matches, tolerance=5.0)
    far = np.linalg.norm(cb_noisy - cb, axis=1) > 5.0
    assert np.array_equal(ok, ~far)
    # a hypothesis scaling by 3 is implausible for one place: nothing supports it
    big = np.diag([3.0, 3.0, 1.0]) @ fa
    assert not affine_consistent(ca, fa, ca * 3.0, big, matches, tolerance=5.0).any()
    assert affine_consistent(ca, fa, ca * 3.0, big, matches, tolerance=5.0, max_scale_change=4.0).all()


def test_a_second_model_explains_a_second_plane():
    rng = np.random.default_rng(2)
    ca = rng.uniform(0, 300, (20, 2))
    left, right = np.eye(3), np.array([[1.3, 0, -40.0], [0, 1.3, 5.0], [0, 0, 1]])
    maps = [left if i < 12 else right for i in range(20)]
    cb = np.array([m[:2, :2] @ c + m[:2, 2] for m, c in zip(maps, ca, strict=True)])
    fa = _frames(ca)
    fb = np.array([m @ f for m, f in zip(maps, fa, strict=True)])
    matches = np.stack([np.arange(20), np.arange(20)], axis=1)
    one = affine_consistent(ca, fa, cb, fb, matches, tolerance=3.0)
    two = affine_consistent(ca, fa, cb, fb, matches, tolerance=3.0, models=2)
    assert one.sum() == 12 and two.all()


def test_recognizer_learns_every_region_or_only_those_seen_twice():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")[:12]]
    every = KeyframeRecognizer()
    twice = KeyframeRecognizer(KeyframeRecognizerConfig(min_views=2))
    for i, image in enumerate(ref):
        every.add(image, i // 4)
        twice.add(image, i // 4)
    regions = sum(len(k.regions) for k in every.keyframes)
    assert len(every.database) == regions
    assert 0 < len(twice.database) < regions
    for i in (1, 5, 9):
        a = every.query(ref[i])
        assert a.place == i // 4 and a.recognized, a.evidence
        assert a.evidence["frame"] == i
    # a place the caller rules out is never answered
    a = every.query(ref[5], allowed=lambda p: p != 1)
    assert a.place != 1


@pytest.mark.parametrize("bad", ["gabor", "orb"])
def test_unknown_descriptor_is_refused(bad):
    with pytest.raises(ValueError, match="descriptor"):
        KeyframeRecognizer(KeyframeRecognizerConfig(descriptor=bad))
    with pytest.raises(ValueError, match="scale_sigma"):
        KeyframeRecognizer(KeyframeRecognizerConfig(scale_sigma=-1.0))


def test_matches_that_change_scale_count_less():
    root = shared_dataset("corridor-dev")
    image = load_image(list_images(root / "ref")[10])
    h, w = image.shape[:2]
    # the middle half blown up to the full frame: a step forward, the scene 2x larger (the
    # matched regions' median scale change is 1.6: detectors pick scales from a discrete set)
    middle = image[h // 4 : h - h // 4, w // 4 : w - w // 4]
    nearer = cv2.resize(middle, (w, h), interpolation=cv2.INTER_CUBIC)
    weighted = KeyframeRecognizer(KeyframeRecognizerConfig(split_shared_regions=False, ratio_weight=False))
    plain = KeyframeRecognizer(KeyframeRecognizerConfig(split_shared_regions=False, ratio_weight=False,
                                                        scale_sigma=0.0))  # fmt: skip
    weighted.add(image, "here")
    plain.add(image, "here")
    diagonal = float(np.hypot(h, w))
    same = weighted.describe(image)
    m_same = weighted.verify(same, 0, diagonal)
    assert weighted.support(0, m_same, same) == pytest.approx(len(m_same))  # same view, same scales
    ahead = weighted.describe(nearer)
    m = weighted.verify(ahead, 0, diagonal)
    assert len(m) >= 10 and plain.support(0, m, ahead) == len(m)
    # exp(-ln(s)^2 / (2 * 0.5^2)): 0.64 for a match that grew 1.6x, 0.38 for 2x
    assert 0.4 * len(m) < weighted.support(0, m, ahead) < 0.75 * len(m)


def test_a_match_counts_by_how_far_its_rivals_are():
    root = shared_dataset("corridor-dev")
    image = load_image(list_images(root / "ref")[10])
    h, w = image.shape[:2]
    middle = image[h // 8 : h - h // 8, w // 8 : w - w // 8]  # a step forward
    nearer = cv2.resize(middle, (w, h), interpolation=cv2.INTER_CUBIC)
    cfg = KeyframeRecognizerConfig(split_shared_regions=False, scale_sigma=0.0)
    rec, unweighted = KeyframeRecognizer(cfg), KeyframeRecognizer(replace(cfg, ratio_weight=False))
    rec.add(image, "here")
    unweighted.add(image, "here")
    diagonal = float(np.hypot(h, w))
    # the same image: every match has distance 0, ratio 0, and counts ln(1 / min_ratio) = ln 20
    same = rec.describe(image)
    m_same = rec.verify(same, 0, diagonal)
    assert len(m_same) >= 50 and rec.support(0, m_same, same) == pytest.approx(np.log(20) * len(m_same))
    # another view: each match counts ln(1 / r), its Lowe ratio among the keyframe's regions
    ahead = rec.describe(nearer)
    m = rec.verify(ahead, 0, diagonal)
    kf = rec.keyframes[0]
    r = lowe_ratios(ahead.descriptors, kf.regions.descriptors, m, kf.regions.centres, 0.05 * diagonal)
    assert len(m) >= 10 and 0 < r.min() and r.max() < 0.9  # every verified match passed the 0.9 test
    assert rec.support(0, m, ahead) == pytest.approx(np.sum(np.log(1 / np.maximum(r, 0.05))))
    assert unweighted.support(0, m, ahead) == len(m)
    with pytest.raises(ValueError, match="did not learn"):
        rec.support(0, np.array([[0, len(kf.regions)]]), ahead)


def test_regions_shared_by_places_of_different_segments_count_for_each_in_part():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")]
    # place "a" twice (frames 10 and 11, two snippets), "b" two frames on, "c" far down the corridor
    views = [(ref[10], "a"), (ref[11], "a"), (ref[12], "b"), (ref[40], "c")]
    counted = KeyframeRecognizerConfig(ratio_weight=False)  # every match 1 before the split
    split, walk = KeyframeRecognizer(counted), KeyframeRecognizer()
    whole = KeyframeRecognizer(replace(counted, split_shared_regions=False))
    for image, place in views:
        split.add(image, place)
        split.end_segment()  # separate snippets: what b's view shares with a's proves neither
        walk.add(image, place)  # one walk: a match to an earlier place may be a revisit
        whole.add(image, place)
    a, a2, b = split.keyframes[0], split.keyframes[1], split.keyframes[2]
    shared_a = [i for i, s in enumerate(a.shared_with) if "b" in s]
    assert len(shared_a) >= 5 and sum("a" in s for s in b.shared_with) >= 5
    # a place's own views in other snippets are no rivals, and nothing is split within one walk
    assert not any("a" in s for kf in (a, a2) for s in kf.shared_with)
    assert all(not s for kf in walk.keyframes for s in kf.shared_with)
    # a match to a region also found in n other places counts 1/(n+1)
    rs = split.describe(ref[10])
    diagonal = float(np.hypot(*ref[10].shape[:2]))
    m = split.verify(rs, 0, diagonal)
    others = np.array([len(a.shared_with[i]) for i in m[:, 1]])
    assert (others == 1).sum() > 0 and others.max() <= 2
    assert split.support(0, m, rs) == pytest.approx(np.sum(1.0 / (1 + others)))
    assert whole.support(0, whole.verify(rs, 0, diagonal), rs) == len(m)
    # ... and the query's answer is built from that support
    got, plain = split.query(ref[10]), whole.query(ref[10])
    assert got.place == "a" and plain.place == "a"
    assert got.evidence["support"]["a"] < plain.evidence["support"]["a"]
    assert got.evidence["support"]["b"] < plain.evidence["support"]["b"]


def test_a_lead_is_taken_over_an_independent_place_or_else_the_runner_up():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")]
    walk = KeyframeRecognizer()
    for f in (10, 11, 12, 40):  # one walk: keyframes 0-2 (frames 10-12) neighbour, 40 is far
        walk.add(ref[f], f)
    whole = walk.query(ref[10])
    assert whole.place == 10 and whole.recognized
    independent = dict(whole.ranking).get(40, 0.0)
    assert whole.evidence["rival"] == independent and whole.score == whole.evidence["best"] - independent
    # without frame 40 every other place neighbours the winner: no lead over nothing
    near_only = walk.query(ref[10], allowed=lambda p: p <= 12)
    assert near_only.place == 10 and near_only.evidence["best"] >= 20
    runner_up = near_only.ranking[1][1]
    assert runner_up > independent and near_only.evidence["rival"] == runner_up
    assert near_only.score == near_only.evidence["best"] - runner_up < whole.score
    # a map of one place: the answer names it and claims no lead
    alone = walk.query(ref[10], allowed=lambda p: p == 10)
    assert alone.place == 10 and alone.score == 0.0 and not alone.recognized


def test_distinct_places_ignore_matches_that_fit_a_look_alike_place_as_well():
    root = shared_dataset("corridor-dev")
    ref = [load_image(p) for p in list_images(root / "ref")]
    cfg = KeyframeRecognizerConfig(distinct_places=True)
    # frame 10 learned at place "a" and, three keyframes later, again at place "d": a perfect
    # look-alike of "a" elsewhere in the building; "c" and "x" in between are other views
    twin = KeyframeRecognizer(cfg)
    for f, place in ((10, "a"), (40, "c"), (50, "x"), (10, "d")):
        twin.add(ref[f], place)
    assert twin._adjacent["a"] == {"c", "x"} and "a" not in twin._adjacent["d"]
    rs = twin.describe(ref[10])
    diagonal = float(np.hypot(*ref[10].shape[:2]))
    m = twin.verify(rs, 0, diagonal)
    assert len(m) >= 20
    # each matched region has its very twin at "d": as close as its partner, so it proves nothing
    assert twin.support(0, m, rs) == 0.0 and twin.support(3, twin.verify(rs, 3, diagonal), rs) == 0.0
    support = twin.query(ref[10]).evidence["support"]
    assert support["a"] == 0.0 and support["d"] == 0.0
    # another view of the place: its matches fit the twins at "a" and "d" equally (up to rounding)
    other = twin.describe(ref[11])
    m11 = twin.verify(other, 0, diagonal)
    assert len(m11) >= 10 and twin.support(0, m11, other) == 0.0
    # a walk's query sees only the allowed map: with "d" hidden, "a" is distinct again
    assert twin.query(ref[10], allowed=lambda p: p != "d").evidence["support"]["a"] > 0
    with pytest.raises(ValueError, match="one row per query region"):
        twin.support(0, m, rs, nearest_by_place=twin.nearest_by_place(rs, m[:5, 0]))
    # the copy right after "a" is an adjacent place (overlapping views), no rival: "a" keeps its support
    near = KeyframeRecognizer(cfg)
    plain = KeyframeRecognizer()
    for f, place in ((10, "a"), (10, "b"), (40, "c"), (50, "x")):
        near.add(ref[f], place)
        plain.add(ref[f], place)
    m_near = near.verify(rs, 0, diagonal)
    assert near.support(0, m_near, rs) > 0.5 * plain.support(0, plain.verify(rs, 0, diagonal), rs) > 0
    assert near.name == "kadir-brady+mst-laf/sift-affine+distinct" and plain.name + "+distinct" == near.name
    # the distances it compares: to each place's nearest learned region, as brute force has them
    rows = np.array([0, 5, len(rs) - 1])
    got = near.nearest_by_place(rs, rows)
    for j, place in enumerate(("a", "b", "c", "x")):
        kfs = [kf for kf in near.keyframes if kf.place == place]
        learned = np.concatenate([kf.regions.descriptors[kf.learned] for kf in kfs])
        want = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * rs.descriptors[rows] @ learned.T)).min(axis=1)
        # a region and its very copy are sqrt(2 - 2 x.y) apart with x.y = 1 up to rounding: one
        # unit in the last place of the product is 1.5e-8 after the root, whichever BLAS kernel ran
        assert got[:, j] == pytest.approx(want, abs=1e-7)
    allowed = np.array([near.keyframes[k].place != "c" for k, _ in near.owner])
    assert np.isinf(near.nearest_by_place(rs, rows, allowed)[:, 2]).all()


def test_matches_tracked_into_the_excluded_recent_frames_do_not_count():
    # a walk down the corridor: each frame its own place, as `slam loops --sequence` adds them
    root = shared_dataset("corridor-dev")
    walk = [load_image(p) for p in list_images(root / "ref")[:13]]
    tracked = KeyframeRecognizer()
    untracked = KeyframeRecognizer(KeyframeRecognizerConfig(skip_tracked=False))
    for rec in (tracked, untracked):
        rec.fit(walk)
        for i, image in enumerate(walk[:12]):
            rec.add(image, i)
    # links: a region found again in the next frame continues its track
    kf = tracked.keyframes
    ends = np.array(tracked._track_end)
    assert (ends[kf[5].track] > 5).sum() > 10
    # frame 12 asked against frames 0-5 (6-11 are the recent past): structure tracked from an
    # allowed frame into frames 6-11 has been in view ever since, and its matches count 0
    allowed = lambda p: p < 6  # noqa: E731
    a, b = tracked.query(walk[12], allowed), untracked.query(walk[12], allowed)
    on, off = a.evidence["support"], b.evidence["support"]
    assert all(on[p] <= off[p] + 1e-12 for p in off)
    assert sum(on.values()) < sum(off.values())
    # with nothing excluded no track ends in a refused frame: every match counts
    a, b = tracked.query(walk[12], lambda p: True), untracked.query(walk[12], lambda p: True)
    assert (a.place, a.score, a.evidence["support"]) == (b.place, b.score, b.evidence["support"])
    # a query without excluded frames (the Table-1 protocol's) is answered as before
    a, b = tracked.query(walk[12]), untracked.query(walk[12])
    assert (a.place, a.score, a.evidence["support"]) == (b.place, b.score, b.evidence["support"])


def test_detection_on_two_threads_equals_one_after_another_and_survives_a_fork():
    import multiprocessing

    import cv2

    from landmarks.recognition.multiscale import detect_at_scales, detect_one

    rng = np.random.default_rng(3)
    grey = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.uint8), (0, 0), 1.2)
    jobs = (("kadir-brady", 1), ("mst-laf", 1), ("mst-laf", 2), ("mst-laf", 3))
    threaded = detect_at_scales(grey, jobs)
    serial = [detect_one(grey, d, f) for d, f in jobs]
    for (ra, pa), (rb, pb) in zip(threaded, serial, strict=True):
        assert [r.center.tolist() for r in ra] == [r.center.tolist() for r in rb] and len(ra)
        assert all(np.array_equal(a.pixels, b.pixels) for a, b in zip(pa, pb, strict=True))
    # a child forked after the pool started makes its own (threads do not survive a fork)
    with multiprocessing.get_context("fork").Pool(1) as pool:
        counts = pool.apply_async(_count_regions, (grey, jobs)).get(timeout=60)  # hangs without the fix
    assert counts == [len(r) for r, _ in serial]


def _count_regions(grey, jobs):
    from landmarks.recognition.multiscale import detect_at_scales

    return [len(r) for r, _ in detect_at_scales(grey, jobs)]
