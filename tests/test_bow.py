"""The ORB bag-of-words baseline (landmarks.recognition.bow and bow_vocabulary): DBoW2's
vocabulary, score and inverted index, the geometric check on HPatches, and the corridor measurement."""

import csv
import time

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from landmarks.recognition.bow import OrbBowConfig, OrbBowRecognizer, extract_orb, verify_pair
from landmarks.recognition.bow_vocabulary import (
    BowDatabase,
    BowVector,
    Vocabulary,
    hamming,
    kmedians,
    l1_score,
    majority_bits,
)
from landmarks.recognition.place import PlaceAnswer


def clustered_descriptors(rng, n_centres=30, per_centre=40, flips=20):
    """Binary descriptors around random centres (``flips`` of 256 bits flipped at random)."""
    centres = rng.integers(0, 256, size=(n_centres, 32), dtype=np.uint8)
    bits = np.unpackbits(np.repeat(centres, per_centre, axis=0), axis=1)
    for row in bits:
        row[rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1), np.repeat(np.arange(n_centres), per_centre)


def textured_image(seed, size=(240, 320)):
    """A synthetic scene of random filled shapes: many ORB corners, different per seed."""
    rng = np.random.default_rng(seed)
    img = np.full(size, 128, np.uint8)
    for _ in range(120):
        colour = int(rng.integers(0, 256))
        x, y = int(rng.integers(0, size[1])), int(rng.integers(0, size[0]))
        if rng.random() < 0.5:
            w, h = int(rng.integers(5, 40)), int(rng.integers(5, 40))
            cv2.rectangle(img, (x, y), (x + w, y + h), colour, -1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(3, 20)), colour, -1)
    return cv2.GaussianBlur(img, (3, 3), 0)


def warp(img, angle_deg=6.0, scale=1.05, shift=(8.0, -5.0)):
    h, w = img.shape
    A = cv2.getRotationMatrix2D((w / 2, h / 2), angle_deg, scale)
    A[:, 2] += shift
    return cv2.warpAffine(img, A, (w, h), borderValue=128)


# --- vocabulary --------------------------------------------------------------------------------


def test_hamming_and_majority_centroid_on_known_bits():
    a = np.zeros((1, 32), np.uint8)
    b = np.zeros((2, 32), np.uint8)
    b[0, 0] = 0b1011_0000
    b[1, :] = 255
    assert hamming(a, b).tolist() == [[3, 256]]
    three = np.zeros((3, 32), np.uint8)
    three[:2, 0] = 0b1000_0000  # set in 2 of 3: majority
    three[2, 1] = 0b0000_0001  # set in 1 of 3: not
    expected = np.zeros(32, np.uint8)
    expected[0] = 0b1000_0000
    assert np.array_equal(majority_bits(three), expected)


def test_kmedians_recovers_well_separated_clusters():
    x, truth = clustered_descriptors(np.random.default_rng(1), n_centres=5, per_centre=50, flips=10)
    cents, labels = kmedians(x, 5, np.random.default_rng(0))
    assert len(cents) == 5
    # Each found cluster is exactly one true cluster (random centres are ~128 bits apart).
    for c in range(5):
        assert len(np.unique(truth[labels == c])) == 1
    assert len(np.unique(labels)) == 5


def test_vocabulary_is_deterministic_and_a_k_ary_tree_of_depth_l():
    x, _ = clustered_descriptors(np.random.default_rng(2))
    sets = np.array_split(x, 12)  # 12 "images"
    v1 = Vocabulary.train(sets, branching=4, levels=3, seed=7)
    v2 = Vocabulary.train(sets, branching=4, levels=3, seed=7)
    v3 = Vocabulary.train(sets, branching=4, levels=3, seed=8)
    assert np.array_equal(v1.centroids, v2.centroids) and np.array_equal(v1.children, v2.children)
    assert np.array_equal(v1.idf, v2.idf)
    assert not (v1.centroids.shape == v3.centroids.shape and np.array_equal(v1.centroids, v3.centroids))
    # Structure: at most k children, depth at most L, children one level deeper, words = leaves.
    assert v1.children.shape[1] == 4 and v1.levels == 3
    for node, ch in enumerate(v1.children):
        for c in ch[ch >= 0]:
            assert v1.depth[c] == v1.depth[node] + 1
    leaves = (v1.children < 0).all(axis=1)
    assert np.array_equal(np.sort(v1.word_of_node[leaves]), np.arange(v1.size))
    assert (v1.word_of_node[~leaves] == -1).all()
    assert 4 < v1.size <= 4**3
    words, nodes = v1.quantize(x, direct_level=1)
    assert words.min() >= 0 and words.max() < v1.size
    assert set(v1.depth[nodes]) <= {1}  # every leaf is at depth >= 1 here
    # idf = log(N / n_i) with n_i the training images holding word i.
    holding = np.array([sum(w in set(v1.quantize(s)[0]) for s in sets) for w in range(v1.size)])
    assert np.allclose(v1.idf, np.log(12 / np.maximum(holding, 1)))


def test_direct_index_nodes_are_the_ancestors_of_the_words():
    x, _ = clustered_descriptors(np.random.default_rng(3))
    v = Vocabulary.train(np.array_split(x, 6), branching=5, levels=3, seed=0)
    parent = np.full(len(v.children), -1)
    for node, ch in enumerate(v.children):
        parent[ch[ch >= 0]] = node
    leaf_of_word = {int(w): n for n, w in enumerate(v.word_of_node) if w >= 0}
    words, nodes = v.quantize(x, direct_level=2)
    for w, n in zip(words, nodes, strict=True):
        up = leaf_of_word[int(w)]
        while v.depth[up] > 2:
            up = parent[up]
        assert up == n


# --- score and inverted index ------------------------------------------------------------------


def test_l1_score_is_one_on_identical_images_and_lower_on_unrelated_ones():
    cfg = OrbBowConfig(levels=3)
    feats = [extract_orb(textured_image(s), cfg) for s in range(6)]
    vocab = Vocabulary.train([f.descriptors for f in feats], 10, 3, seed=0)
    bows = [vocab.bow(vocab.quantize(f.descriptors)[0]) for f in feats]
    again = vocab.bow(vocab.quantize(extract_orb(textured_image(0), cfg).descriptors)[0])
    assert l1_score(bows[0], again) == pytest.approx(1.0)
    warped = vocab.bow(vocab.quantize(extract_orb(warp(textured_image(0)), cfg).descriptors)[0])
    unrelated = [l1_score(bows[0], b) for b in bows[1:]]
    assert l1_score(bows[0], warped) > max(unrelated)
    assert all(0.0 <= s < 1.0 for s in unrelated)
    assert l1_score(bows[0], bows[1]) == pytest.approx(l1_score(bows[1], bows[0]))
    for b in bows:
        assert b.weights.sum() == pytest.approx(1.0) and (b.weights > 0).all()
        assert (np.diff(b.words) > 0).all()


def test_inverted_index_scores_equal_brute_force_scores():
    rng = np.random.default_rng(4)
    db = BowDatabase()
    bags = []
    for _ in range(40):
        words = np.unique(rng.integers(0, 300, size=int(rng.integers(1, 60))))
        w = rng.random(len(words))
        bags.append(BowVector(words, w / w.sum()))
        db.add(bags[-1])
    db.add(BowVector(np.zeros(0, np.int64), np.zeros(0)))  # an image without features
    for q in [*bags[:5], BowVector(np.array([5, 299]), np.array([0.5, 0.5]))]:
        fast = db.query(q)
        assert np.allclose(fast, db.brute_force(q), atol=1e-12)
        assert np.allclose(fast[:40], [l1_score(q, b) for b in bags], atol=1e-12)
        assert fast[-1] == 0.0
    assert db.query(bags[3])[3] == pytest.approx(1.0)


# --- recognizer on synthetic scenes ------------------------------------------------------------


def test_recognizer_answers_the_warped_place_and_respects_allowed():
    scenes = {name: textured_image(seed) for seed, name in enumerate("ABCD")}
    rec = OrbBowRecognizer(OrbBowConfig(levels=3))
    with pytest.raises(RuntimeError, match="fit"):
        rec.add(scenes["A"], "A")
    rec.fit(list(scenes.values()))
    for name, img in scenes.items():
        rec.add(img, name)
    rec.add(textured_image(1), "B")  # a second image of place B
    answer = rec.query(warp(scenes["C"]))
    assert isinstance(answer, PlaceAnswer)
    assert answer.place == "C" and answer.score == answer.evidence["inliers"] >= 20
    assert answer.ranking[0] == ("C", answer.score)
    assert [s for _, s in answer.ranking] == sorted((s for _, s in answer.ranking), reverse=True)
    assert answer.evidence["frame"] == 2 and answer.evidence["bow_place"] == "C"
    # The true place excluded: nothing else is geometrically consistent with the query.
    refused = rec.query(warp(scenes["C"]), allowed=lambda p: p != "C")
    assert refused.place is None and refused.score == 0.0
    assert all(p != "C" for p, _ in refused.ranking)
    # Re-fitting keeps the stored images, re-quantized in the new vocabulary.
    rec.fit([textured_image(s) for s in range(10, 14)])
    assert rec.query(warp(scenes["A"])).place == "A"


# --- real data ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def churchill():
    root = shared_dataset("hpatches-v-churchill")
    # Half resolution (384 wide, 512 high): the homographies conjugated by the scaling.
    S = np.diag([0.5, 0.5, 1.0])
    imgs = [
        cv2.resize(cv2.imread(str(root / f"{i}.png")), (384, 512), interpolation=cv2.INTER_AREA)
        for i in range(1, 7)
    ]
    Hs = [S @ np.loadtxt(root / f"H_1_{k}") @ np.linalg.inv(S) for k in range(2, 7)]
    return imgs, Hs


def test_churchill_geometric_inliers_agree_with_the_true_homography(churchill):
    imgs, Hs = churchill
    cfg = OrbBowConfig()
    rec = OrbBowRecognizer(cfg)
    rec.fit(imgs)
    f1 = rec.describe(imgs[0])
    # Measured (1000 ORB features a view): inliers 180, 79, 34, 372 for views 2-5, of which 98, 92,
    # 79, 100 % lie within 5 px of the true homography's transfer (a fundamental matrix also admits
    # wrong matches along epipolar lines); floors about 0.6x the counts, agreement less 0.05-0.15.
    floors = {2: (120, 0.9), 3: (55, 0.8), 4: (16, 0.6), 5: (220, 0.95)}
    for k, H in enumerate(Hs, start=2):
        fk = rec.describe(imgs[k - 1])
        v = verify_pair(f1, fk, cfg)
        m = v.matches[v.inliers]
        p = cv2.perspectiveTransform(f1.points[m[:, 0]].reshape(-1, 1, 2).astype(np.float64), H).reshape(
            -1, 2
        )
        agree = float(np.mean(np.linalg.norm(p - fk.points[m[:, 1]], axis=1) < 5.0)) if len(m) else 0.0
        if k in floors:
            assert v.n_inliers >= max(floors[k][0], cfg.min_inliers), (k, v.n_inliers)
            assert agree >= floors[k][1], (k, agree)
        else:
            # View 6 (the strongest perspective): 45 tentative matches, 12 "inliers" of which half
            # agree with the truth - below min_inliers, so the check refuses it.
            assert v.n_inliers < cfg.min_inliers or agree >= 0.5, (k, v.n_inliers, agree)


def corridor_measurement(config: OrbBowConfig | None = None) -> dict:
    """Train on the reference traversal, store each reference frame as its own place, answer
    every query frame; top-1 accuracy and the recall at 100 % precision over the score."""
    root = shared_dataset("corridor-dev")

    def load(folder):
        return [cv2.resize(cv2.imread(str(p)), (320, 240)) for p in sorted((root / folder).glob("*.jpg"))]

    refs, queries = load("ref"), load("query")
    with open(root / "ground_truth.csv") as f:
        truth = {int(r["query"]): {int(v) for v in r["matching_refs"].split()} for r in csv.DictReader(f)}
    rec = OrbBowRecognizer(config)
    rec.fit(refs)
    for i, img in enumerate(refs):
        rec.add(img, i)
    start = time.perf_counter()
    answers = [rec.query(q) for q in queries]
    per_query = (time.perf_counter() - start) / len(queries)
    correct = [a.place is not None and a.place in truth[i] for i, a in enumerate(answers)]
    wrong_scores = [a.score for a, ok in zip(answers, correct, strict=True) if a.place is not None and not ok]
    threshold = max(wrong_scores, default=0.0)
    return {
        "queries": len(queries),
        "recognized": sum(a.place is not None for a in answers),
        "top1": sum(correct) / len(queries),
        "recall_at_precision_1": sum(
            ok and a.score > threshold for a, ok in zip(answers, correct, strict=True)
        )
        / len(queries),
        # Answers within 3 frames of the true window: the corridor's forward view shares most of
        # the scene with frames a few metres further on.
        "near": sum(
            a.place is not None and min(abs(a.place - g) for g in truth[i]) <= 3
            for i, a in enumerate(answers)
        ),
        "bow_top1": sum(a.evidence["bow_place"] in truth[i] for i, a in enumerate(answers)) / len(queries),
        "seconds_per_query": per_query,
    }


def test_corridor_place_recognition_measurement():
    fig = corridor_measurement()
    # Measured with the defaults (docs/results/orb_bow.md): 52 of 56 queries recognized, top-1 34/56 =
    # 0.61 (BoW alone 34/56), all 52 answers within 3 frames of the true window; recall at 100 %
    # precision 2/56: near misses (a frame 3-4 ahead) carry up to 42 inliers.
    assert fig["queries"] == 56
    assert fig["recognized"] >= 45
    assert fig["top1"] >= 0.5
    assert fig["bow_top1"] >= 0.5
    assert fig["near"] >= 0.9 * fig["recognized"]
