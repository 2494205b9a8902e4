"""The place-recognition baseline: ORB features, a DBoW2 bag of binary words and a geometric check.

What an ORB-SLAM user gets for loop detection, without the map: Galvez-Lopez and Tardos, "Bags
of binary words for fast place recognition in image sequences", IEEE T-RO 28(5), 2012 (DBoW2 and
DLoopDetector), with the matching rules of Mur-Artal, Montiel and Tardos, "ORB-SLAM", IEEE T-RO
31(5), 2015:

1. ORB features (Rublee et al., ICCV 2011) through OpenCV, with ORB-SLAM's pyramid (8 levels,
   scale 1.2) and FAST threshold;
2. each image's bag of words in a vocabulary trained unsupervised
   (:mod:`landmarks.recognition.bow_vocabulary`: hierarchical k-medians, tf-idf, L1 score, inverted index);
3. the best-scoring stored images are verified: ORB matches restricted to features under the
   same vocabulary node (DBoW2's direct index, ORB-SLAM's ``SearchByBoW``: Hamming distance below
   50, nearest/second ratio 0.75, one-to-one, rotation-histogram consistency), then a fundamental
   matrix by RANSAC (DLoopDetector's check); the inlier count is the evidence.

A place's score is the best of its images' (no DBoW2 "islands": the stored places need not be
frames of one sequence, and the harness labels neighbouring frames itself).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from landmarks.image import grey as to_grey
from landmarks.recognition.bow_vocabulary import BowDatabase, BowVector, Vocabulary
from landmarks.recognition.camera_mask import camera_pixels
from landmarks.recognition.place import PlaceAnswer

__all__ = ["OrbBowConfig", "OrbBowRecognizer", "OrbFeatures", "Verification", "extract_orb", "verify_pair"]


@dataclass
class OrbBowConfig:
    """Parameters of the ORB bag-of-words baseline; defaults are ORB-SLAM's / DBoW2's where they
    give one, and chosen on the real corridor otherwise (docs/results/orb_bow.md).

    Attributes
    ----------
    n_features : int
        ORB features per image at most (ORB-SLAM's 1000 at 640x480; small, upsampled frames
        hold fewer corners than that).
    scale_factor, n_levels : float, int
        ORB-SLAM's image pyramid: 1.2 and 8 levels.
    fast_threshold : int
        FAST threshold: ORB-SLAM's fallback ``minThFAST`` 7, which it uses in low-contrast cells;
        OpenCV's ORB has no per-cell fallback, and at ``iniThFAST`` 20 blurred, upsampled
        low-contrast frames give few features and far fewer recognitions
        (docs/results/orb_bow.md).
    dark_level, dark_margin : int
        Optional mask: no features where the image (box-blurred over 9x9 pixels) is darker than
        ``dark_level`` nor within ``dark_margin`` pixels of such places, e.g. a fisheye's black
        rim.  Off by default (``dark_level = 0``): on the fisheye corridor the rim's corners, the
        same in every frame, did not produce false answers, while the mask cost features of the
        walls next to the rim, and recognitions with them (docs/results/orb_bow.md).
    branching, levels : int
        Vocabulary tree ``k`` (DBoW2: 10) and ``L``.  ORB-SLAM's L = 6 assumes a vocabulary
        trained on ~10^7 descriptors; on the ~10^4-10^5 descriptors of a few hundred frames L = 4
        gives up to 10^4 words (docs/results/orb_bow.md).
    seed : int
        Seed of the vocabulary's k-means++ draws.
    direct_level : int
        Level (from the root) of the direct-index nodes within which features are matched
        (ORB-SLAM: level 2 of its 6-level tree).
    n_candidates : int
        Stored images verified per query, the best by BoW score.
    max_hamming : int
        Largest Hamming distance of a match.  ORB-SLAM's ``TH_LOW`` is 50 of 256 bits; between
        two traversals of blurred, upsampled frames true matches are further apart, and 64 keeps
        many more of them while unrelated pairs still stay below ``min_inliers``
        (docs/results/orb_bow.md).
    fixed_margin : int
        Optional mask: no features within this many pixels of the camera's fixed pixels
        (:func:`landmarks.recognition.camera_mask.fixed_pixels` of the images given to
        :meth:`OrbBowRecognizer.fit`, at its default ``relative_std``, as the salient-region
        recognizer's default; call ``fit`` before adding images).  Off by default (0): on the
        fisheye corridor a margin helped in some settings and hurt in others, so it is no default
        (docs/results/loops.md).
    ratio : float
        Nearest/second-nearest distance ratio (ORB-SLAM's loop-closing matcher 0.75; 0.8 is
        Lowe's value, chosen for the same reason as ``max_hamming``).
    check_orientation : bool
        Keep only matches in the three main bins of the 30-bin histogram of keypoint angle
        differences (ORB-SLAM).  Off by default: under strong fisheye distortion the rotation
        between views is not one angle across the image, and the check drops many true matches,
        and recognitions with them (docs/results/orb_bow.md).
    ransac_threshold : float
        Epipolar distance (pixels) of a fundamental-matrix inlier (DLoopDetector: 2 px).
    ransac_confidence, ransac_iterations : float, int
        RANSAC's confidence and iteration cap.
    min_inliers : int
        Inliers for a candidate to be accepted.  ORB-SLAM asks 20 BoW matches and 20 Sim3
        inliers of a loop candidate, DLoopDetector 12 fundamental-matrix points; 15 sits just
        above what RANSAC finds between unrelated frames, while keeping the weaker true pairs
        (docs/results/orb_bow.md).
    """

    n_features: int = 1000
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 7
    dark_level: int = 0
    dark_margin: int = 10
    fixed_margin: int = 0
    branching: int = 10
    levels: int = 4
    seed: int = 0
    direct_level: int = 2
    n_candidates: int = 5
    max_hamming: int = 64
    ratio: float = 0.8
    check_orientation: bool = False
    ransac_threshold: float = 2.0
    ransac_confidence: float = 0.99
    ransac_iterations: int = 2000
    min_inliers: int = 15


@dataclass
class OrbFeatures:
    """One image's ORB features and their words.

    Attributes
    ----------
    points : ndarray, shape (n, 2), float32
        Keypoint positions (x, y) in the input image's pixels.
    angles : ndarray, shape (n,)
        Keypoint orientations, degrees.
    descriptors : ndarray, shape (n, 32), uint8
    words, nodes : ndarray, shape (n,), int
        Vocabulary word and direct-index node of each feature (empty until quantized).
    bow : BowVector or None
    """

    points: np.ndarray
    angles: np.ndarray
    descriptors: np.ndarray
    words: np.ndarray
    nodes: np.ndarray
    bow: BowVector | None = None

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class Verification:
    """The geometric check of one image pair.

    Attributes
    ----------
    matches : ndarray, shape (m, 2), int
        Tentative matches (index in the first image, index in the second).
    inliers : ndarray, shape (m,), bool
        Matches consistent with the fitted fundamental matrix.
    model : ndarray, shape (3, 3) or None
    """

    matches: np.ndarray
    inliers: np.ndarray
    model: np.ndarray | None

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def _grey(image: np.ndarray) -> np.ndarray:
    return to_grey(image, require_uint8=True)


def valid_mask(grey: np.ndarray, dark_level: int, margin: int, scene: np.ndarray | None = None
               ) -> np.ndarray | None:  # fmt: skip
    """Where features may be detected: not in or near the near-black parts (a fisheye rim), and
    only where ``scene`` (0/1, :func:`scene_mask`) is 1 when it is given for this image size."""
    valid = None
    if dark_level > 0:
        valid = (cv2.blur(grey, (9, 9)) >= dark_level).astype(np.uint8)
        if margin > 0:
            valid = cv2.erode(valid, _disc(margin), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    if scene is not None and scene.shape == grey.shape:
        valid = scene if valid is None else valid & scene
    return None if valid is None else valid * np.uint8(255)


def scene_mask(fixed: np.ndarray | None, margin: int) -> np.ndarray | None:
    """0/1 mask of the pixels farther than ``margin`` from the camera's ``fixed`` pixels (None:
    no mask, with no fixed pixels or ``margin`` 0)."""
    if fixed is None or margin <= 0:
        return None
    return 1 - cv2.dilate(fixed.astype(np.uint8), _disc(margin))


def _disc(radius: int) -> np.ndarray:
    """A disc of ``radius`` pixels, the structuring element of both masks' margins."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def extract_orb(image: np.ndarray, config: OrbBowConfig | None = None, scene: np.ndarray | None = None
                ) -> OrbFeatures:  # fmt: skip
    """ORB keypoints and descriptors (OpenCV), not yet quantized; ``scene``: where features may
    be (:func:`scene_mask`; default everywhere but where ``config``'s dark mask says)."""
    c = config or OrbBowConfig()
    orb = cv2.ORB_create(
        nfeatures=c.n_features, scaleFactor=c.scale_factor, nlevels=c.n_levels, fastThreshold=c.fast_threshold
    )
    grey = _grey(image)
    mask = valid_mask(grey, c.dark_level, c.dark_margin, scene)
    kps, desc = orb.detectAndCompute(grey, mask)
    if desc is None:
        desc = np.zeros((0, 32), dtype=np.uint8)
    empty = np.zeros(len(kps), dtype=np.int64)
    return OrbFeatures(
        points=np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2),
        angles=np.array([k.angle for k in kps], dtype=np.float64),
        descriptors=desc,
        words=empty,
        nodes=empty.copy(),
    )


def _rotation_consistent(angles_a: np.ndarray, angles_b: np.ndarray, bins: int = 30) -> np.ndarray:
    """ORB-SLAM's rotation check: the matches in the three most populated bins of the
    histogram of angle differences (bins holding less than a tenth of the first are dropped)."""
    diff = np.mod(angles_a - angles_b, 360.0)
    b = np.minimum((diff * bins / 360.0).astype(int), bins - 1)
    counts = np.bincount(b, minlength=bins)
    top = np.argsort(-counts, kind="stable")[:3]
    top = top[counts[top] > 0.1 * counts[top[0]]]
    return np.isin(b, top)


def match_features(a: OrbFeatures, b: OrbFeatures, config: OrbBowConfig | None = None) -> np.ndarray:
    """ORB matches of ``a`` in ``b`` between features under the same direct-index node.

    ORB-SLAM's ``SearchByBoW``: for each feature of ``a`` the nearest and second-nearest
    features of ``b`` in its node; kept when the nearest is within ``max_hamming`` bits and
    below ``ratio`` times the second; each feature of ``b`` keeps its best match; then the
    rotation-histogram check.

    Returns
    -------
    ndarray, shape (m, 2), int
        Pairs (index in a, index in b).
    """
    c = config or OrbBowConfig()
    if not len(a) or not len(b):
        return np.zeros((0, 2), dtype=np.int64)
    mask = (a.nodes[:, None] == b.nodes[None, :]).astype(np.uint8)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a.descriptors, b.descriptors, k=2, mask=mask)
    best: dict[int, tuple[int, float]] = {}
    for pair in knn:
        if not pair:
            continue
        m = pair[0]
        second = pair[1].distance if len(pair) > 1 else 256.0
        if m.distance > c.max_hamming or m.distance >= c.ratio * second:
            continue
        if m.trainIdx not in best or m.distance < best[m.trainIdx][1]:
            best[m.trainIdx] = (m.queryIdx, m.distance)
    pairs = np.array([(q, t) for t, (q, _) in best.items()], dtype=np.int64).reshape(-1, 2)
    if c.check_orientation and len(pairs):
        pairs = pairs[_rotation_consistent(a.angles[pairs[:, 0]], b.angles[pairs[:, 1]])]
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


def verify_pair(a: OrbFeatures, b: OrbFeatures, config: OrbBowConfig | None = None) -> Verification:
    """Match ``a`` to ``b`` and fit a fundamental matrix by RANSAC (DLoopDetector's check).

    A pair with fewer tentative matches than ``min_inliers`` (or than the 8 points RANSAC
    needs) is not fitted and has no inliers.
    """
    c = config or OrbBowConfig()
    pairs = match_features(a, b, c)
    none = Verification(pairs, np.zeros(len(pairs), dtype=bool), None)
    if len(pairs) < max(8, c.min_inliers):
        return none
    F, mask = cv2.findFundamentalMat(
        a.points[pairs[:, 0]],
        b.points[pairs[:, 1]],
        cv2.FM_RANSAC,
        c.ransac_threshold,
        c.ransac_confidence,
        c.ransac_iterations,
    )
    if F is None or mask is None:
        return none
    return Verification(pairs, mask.ravel().astype(bool), F[:3])


class OrbBowRecognizer:
    """Place recognition with ORB, a DBoW2 vocabulary and a fundamental-matrix check.

    ``fit`` trains the vocabulary, ``add`` stores map images with their place, ``query``
    answers the place of an image:

    * every stored image is scored by the L1 score of its bag of words (inverted index); images
      whose place ``allowed`` refuses are left out;
    * the ``n_candidates`` best are verified (:func:`verify_pair`); the answer is the place of
      the candidate with the most fundamental-matrix inliers, when it has at least
      ``min_inliers``, else ``None``;
    * ``score`` is that inlier count (0 when nothing is recognized): the evidence a threshold
      sweep should order by, since BoW scores of look-alike places overlap those of true ones;
    * ``ranking``: every verified candidate place with its inlier count (a place's count is
      the best of its verified images), best first, ties by BoW score;
    * ``evidence``: ``inliers``, ``matches``, ``bow_score`` and ``frame`` (the stored image's
      index in ``add`` order) of the answer (or of the best candidate when none passes),
      ``bow_ratio`` (best over second-best place BoW score, DBoW2's margin), ``bow_place``
      (the place of the best BoW score, the answer without a geometric check) and
      ``candidates``.

    Parameters
    ----------
    config : OrbBowConfig, optional
    vocabulary : Vocabulary, optional
        A vocabulary trained beforehand (e.g. on another image set, as ORB-SLAM ships one);
        ``fit`` is then optional.
    """

    name = "orb-bow"

    def __init__(self, config: OrbBowConfig | None = None, vocabulary: Vocabulary | None = None) -> None:
        self.config = config or OrbBowConfig()
        self.vocabulary = vocabulary
        self.database = BowDatabase()
        self.features: list[OrbFeatures] = []
        self.places: list[Hashable] = []
        self._images_of: dict[Hashable, list[int]] = {}  # place -> indices into ``features``
        self._scene: np.ndarray | None = None  # away from the camera's pixels (``fixed_margin``)

    def __len__(self) -> int:
        return len(self.features)

    def describe(self, image: np.ndarray) -> OrbFeatures:
        """ORB features of an image, quantized in the vocabulary, with their bag of words."""
        if self.vocabulary is None:
            raise RuntimeError("no vocabulary: call fit() with training images first")
        f = extract_orb(image, self.config, self._scene)
        self._quantize(f)
        return f

    def _quantize(self, f: OrbFeatures) -> None:
        assert self.vocabulary is not None
        f.words, f.nodes = self.vocabulary.quantize(f.descriptors, self.config.direct_level)
        f.bow = self.vocabulary.bow(f.words)

    def fit(self, images: Sequence[np.ndarray]) -> None:
        """Train the vocabulary on these images' ORB descriptors (unsupervised); images stored
        before are re-quantized in the new vocabulary."""
        c = self.config
        # dilated once here, not for every image described
        self._scene = scene_mask(camera_pixels(images), c.fixed_margin) if c.fixed_margin > 0 else None
        sets = [extract_orb(im, c, self._scene).descriptors for im in images]
        self.vocabulary = Vocabulary.train(sets, c.branching, c.levels, c.seed)
        self.database = BowDatabase()
        for f in self.features:
            self._quantize(f)
            assert f.bow is not None
            self.database.add(f.bow)

    def add(self, image: np.ndarray, place: Hashable, *, described: OrbFeatures | None = None) -> None:
        """Store one map image labelled with its place (``described``: its :meth:`describe`, if at
        hand)."""
        f = self.describe(image) if described is None else described
        assert f.bow is not None
        self.database.add(f.bow)
        self._images_of.setdefault(place, []).append(len(self.features))
        self.features.append(f)
        self.places.append(place)

    def scores(self, described: OrbFeatures, places: Sequence[Hashable]) -> np.ndarray:
        """Per place, the best bag-of-words score ``described`` (a query's :meth:`describe`) has
        with one of its images (0 for a place the map does not hold): DBoW2's ``s(v_t, v_j)``,
        the score its one-walk decision normalizes (:mod:`landmarks.recognition.walk`).  One
        inverted-index query for every stored image; no geometric check (on the corridor walk,
        checking the walk decision's answer by its fundamental-matrix inliers lost more right
        answers than false ones, docs/results/loop-walk.md)."""
        assert described.bow is not None
        all_scores = self.database.query(described.bow) if len(self) else np.zeros(0)
        return np.array([max((float(all_scores[i]) for i in self._images_of.get(p, ())), default=0.0)
                         for p in places])  # fmt: skip

    def query(self, image: np.ndarray, allowed: Callable[[Hashable], bool] | None = None, *,
              described: OrbFeatures | None = None) -> PlaceAnswer:  # fmt: skip
        """The place shown by ``image`` among the stored places ``allowed`` accepts
        (``described``: its :meth:`describe`, if at hand)."""
        f = self.describe(image) if described is None else described
        assert f.bow is not None
        scores = self.database.query(f.bow) if len(self) else np.zeros(0)
        if allowed is not None:
            verdict: dict[Hashable, bool] = {}
            ok = np.array([verdict.setdefault(p, bool(allowed(p))) for p in self.places], dtype=bool)
            scores = np.where(ok, scores, -1.0)
        order = [int(i) for i in np.argsort(-scores, kind="stable") if scores[i] > 0]
        place_bow: dict[Hashable, float] = {}
        for i in order:
            place_bow.setdefault(self.places[i], float(scores[i]))
        top2 = [*list(place_bow.values())[:2], 0.0, 0.0][:2]
        evidence: dict = {
            "bow_place": next(iter(place_bow), None),
            # DBoW2's margin of the best place over the second; inf when only one place scores.
            "bow_ratio": top2[0] / top2[1] if top2[1] > 0 else (float("inf") if top2[0] > 0 else 0.0),
            "candidates": 0,
            "inliers": 0,
        }
        checked = []
        for i in order[: self.config.n_candidates]:
            v = verify_pair(f, self.features[i], self.config)
            checked.append((v.n_inliers, float(scores[i]), i, len(v.matches)))
        evidence["candidates"] = len(checked)
        if not checked:
            return PlaceAnswer(None, 0.0, [], evidence)
        checked.sort(key=lambda t: (-t[0], -t[1]))
        ranking: dict[Hashable, float] = {}
        for n, _, i, _ in checked:
            ranking.setdefault(self.places[i], float(n))
        inliers, bow_score, frame, matches = checked[0]
        evidence.update(inliers=inliers, matches=matches, bow_score=bow_score, frame=frame)
        if inliers < self.config.min_inliers:
            return PlaceAnswer(None, 0.0, list(ranking.items()), evidence)
        return PlaceAnswer(self.places[frame], float(inliers), list(ranking.items()), evidence)
