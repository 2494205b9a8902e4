"""Place recognition by keyframe retrieval and spatial verification of salient regions.

The second salient-patch recognizer (beside :class:`landmarks.recognition.PatchRecognizer`, which
votes landmark by landmark and verifies each vote with the patch matcher of seed 001, Fraundorfer,
Bischof and Ober's natural salient patches).  Where each region alone proves little -- look-alike
doors, low resolution, two walks under different light -- the evidence for a place is how many of
its regions match *in the same arrangement*:

1. Regions: the scale-saliency regions of seed 000 (Kadir–Brady salient regions with Gabor
   descriptors) and seed 001's interest-point clusters, the latter also on the image upsampled
   one octave (a small image holds too few clusters at a single scale); each
   normalized through its local affine frame and described by RootSIFT of the normalized patch.
2. Learning: the regions of every added image go into the
   :class:`~landmarks.database.LocationDatabase` with their keyframe and place, once found in
   ``min_views`` consecutive images (1: every region).
3. Retrieval: each query region's nearest landmarks vote for their keyframes; the
   ``candidates`` keyframes with most votes are verified.
4. Verification: mutual nearest neighbours with Lowe's ratio test between the query and the
   keyframe (the second nearest sought away from the nearest: pooled detectors find one
   structure several times), then the largest set consistent with one correspondence's affine
   map (:func:`landmarks.recognition.spatial.affine_consistent`, Philbin et al., CVPR 2007).
5. Decision: a place's evidence is the verified matches of its keyframes summed, each counting
   ``ln(1 / r)`` for its Lowe ratio ``r`` (a match with a near rival in the keyframe, a door
   among look-alike doors, says little), a match to a region that also verified in ``n`` other
   places while learning times ``1 / (n + 1)``
   (seed 000 learns only regions distinct within their image; this is the same across places);
   the answer is the best place, its score the margin over the best *independent* rival -- a
   place none of whose keyframes is among the winner's neighbours in the walk (adjacent views
   share what they see, so they are no evidence against each other), or the runner-up when the
   map holds no such place.  With ``distinct_places``, a match counts only when no learned
   region of a non-adjacent other place is as close to its query region (look-alike buildings).

How it compares with ORB and a bag of words on the real corridor: docs/results/loops.md.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from landmarks.database import LocationDatabase
from landmarks.image import grey as to_grey
from landmarks.kadir_brady import KadirBradyParams
from landmarks.patch_descriptor import describe_patches, patch_contrast
from landmarks.recognition.camera_mask import camera_pixels, fixed_fraction
from landmarks.recognition.multiscale import detect_at_scales
from landmarks.recognition.place import PlaceAnswer
from landmarks.recognition.spatial import (
    SAME,
    affine_consistent,
    affine_scale,
    lowe_ratios,
    mutual_ratio_matches,
    nearest_by_group,
)
from landmarks.threads import map_in_threads
from landmarks.types import Landmark, Patch, Region


def _many_salient_regions() -> KadirBradyParams:
    # seed 000 keeps the 20 most salient regions; a spatial check needs more correspondences
    return KadirBradyParams(max_regions=100, min_saliency_fraction=0.02)


@dataclass(frozen=True)
class KeyframeRecognizerConfig:
    """Settings of :class:`KeyframeRecognizer`.

    Attributes
    ----------
    detectors : tuple of (str, int)
        Region detectors (:func:`landmarks.detect_regions`) with the integer factor the image is
        upsampled by before detection; regions of all of them are pooled.
    kadir_brady : KadirBradyParams
        Scale-saliency settings: up to 100 regions down to 2 % of the best saliency.
    descriptor : {"sift", "patch"}
        Unit-norm patch descriptor (:func:`landmarks.patch_descriptor.describe_patches`).
    min_patch_contrast : float
        Regions whose normalized patch is flatter than this (grey-level std) are dropped.
    min_views : int
        Consecutive images a region must be found in before it is learned (1: every region).
    top_k : int
        Landmarks each query region votes for in the retrieval step.
    candidates : int
        Keyframes verified per query, most votes first.
    ratio : float
        Lowe's ratio test of the query-to-keyframe matches (and of the links between
        consecutive images when ``min_views > 1``).
    tolerance : float
        Affine-consistency tolerance as a fraction of the image diagonal (20 px at 320x240).
    distinct_radius : float
        Lowe's second-nearest match is sought among regions centred farther than this
        (fraction of the diagonal) from the nearest: the same structure found by two detectors
        or at two scales is no rival.
    max_scale_change : float
        Largest scale change of an affine hypothesis.
    models : int
        Affine maps per keyframe (:func:`landmarks.recognition.spatial.affine_consistent`).
    min_support : float
        Support (verified matches weighted as ``ratio_weight``, ``split_shared_regions`` and
        ``scale_sigma`` say) the best place needs to be recognized.  1.0 and ``min_margin`` 0.25:
        the 4 and 1 verified matches an unweighted count would ask, times the typical weight
        ``ln(1 / r)`` of a verified match on the tuning set (corridor-dev), rounded.  So one
        match far closer than any rival (``r <= 1/e``, weight >= 1) can reach it alone; the
        margin over the independent rival still has to follow.
    min_margin : float
        ... and its lead over the best independent rival (the score; see :meth:`query`).
    neighbour_keyframes : int
        Keyframes this close in the walk (same segment) are neighbours: not rivals.
    split_shared_regions : bool
        A learned region that also verifies in keyframes of ``n`` other places, taken in other
        segments of the training walk, counts ``1 / (n + 1)`` toward each: what places share
        cannot tell them apart (seed 000's distinctiveness filter, applied across places).  Each
        added image is verified against the earlier keyframes of other segments, so an image
        added later can lower the support of earlier places (add every image before querying, as
        both protocols of :mod:`slam.evaluation.loops` do); one continuous walk (no ``end_segment``)
        has nothing to split.
    ratio_weight : bool
        A verified match counts ``ln(1 / r)``, ``r`` its Lowe ratio (its distance over the
        distance to the keyframe's second nearest distinct region,
        :func:`landmarks.recognition.spatial.lowe_ratios`,
        floored at ``min_ratio``): a match whose region has a near rival in the keyframe -- a door
        among look-alike doors -- says little, one far closer than any rival says much (Lowe,
        IJCV 2004: the ratio separates correct from chance matches).  False: every match counts 1.
    min_ratio : float
        Floor of ``r`` (a match without a rival in the keyframe, ``r = 0``, counts ``ln(1 / min_ratio)``).
    scale_sigma : float
        A verified match counts ``exp(-ln(s)^2 / (2 scale_sigma^2))``, ``s`` the scale change
        between its two regions (0: every match counts in full).  Views from the same spot see
        shared structure at the same scale; a view from farther down a corridor sees the far part
        of the same scene smaller, and so resembles the place ahead of it.
    distinct_places : bool
        A verified match counts only when its query region is closer (in descriptor distance) to
        its partner than to every learned region of the map's other places, adjacent places
        excepted: a region that resembles structure elsewhere in the building as much as its
        partner -- a door among the building's look-alike doors -- proves nothing, however well
        it fits the arrangement (Lowe's ratio test at ratio 1 over the whole map instead of one
        keyframe; seed 000's distinctiveness filter at the database level).  Adjacent places
        have keyframes within ``neighbour_keyframes`` of each other in the order images were
        added, across a segment break too (the Table-1 protocol's places are consecutive
        stretches of one traversal): their views overlap, so they show the same structure.  Costs
        one descriptor product of the matched query regions against every learned region a query.
    skip_tracked : bool
        A verified match counts 0 when its learned region was found again in each following image
        of the walk up to one the query may not use (a ``query`` with ``allowed``, as a walk's
        query excludes its last few seconds): that structure has been in view ever since, so
        finding it again is tracking, not a revisit.  ORB-SLAM discards the keyframes covisible
        with the current one from its loop candidates for the same reason (Mur-Artal et al., IEEE
        T-RO 2015, Sec. VII-A).  Links are the consecutive images' verified matches (the ones
        ``min_views`` counts); costs one verification per added image.  No effect on a query
        without ``allowed`` (the Table-1 protocol's).
    max_fixed_fraction : float
        Regions whose normalized patch has more than this fraction of its pixels on the camera's
        fixed pixels are dropped (:func:`landmarks.recognition.camera_mask.fixed_pixels` of the images given
        to :meth:`KeyframeRecognizer.fit`): a fisheye's rim, the robot's own body, an overlay sit
        at the same image position in every frame, and a region on them matches itself there, at
        scale 1, in every other frame -- evidence for every place at once.  0.2, a fifth of the
        patch, set before measuring; 1.0 keeps every region.  It drops a few regions of fisheye
        frames and none of a camera without fixed pixels (docs/results/loops.md).
    fixed_relative_std : float
        A pixel is the camera's when its grey level's standard deviation over the frames is below
        this fraction of the median pixel's (:func:`landmarks.recognition.camera_mask.fixed_pixels`).
    """

    detectors: tuple[tuple[str, int], ...] = (
        ("kadir-brady", 1), ("mst-laf", 1), ("mst-laf", 2), ("mst-laf", 3),
    )  # fmt: skip
    kadir_brady: KadirBradyParams = field(default_factory=_many_salient_regions)
    descriptor: str = "sift"
    min_patch_contrast: float = 4.0
    min_views: int = 1
    top_k: int = 3
    candidates: int = 20
    ratio: float = 0.9
    tolerance: float = 0.05
    max_scale_change: float = 2.0
    models: int = 1
    distinct_radius: float = 0.05
    min_support: float = 1.0
    min_margin: float = 0.25
    neighbour_keyframes: int = 2
    split_shared_regions: bool = True
    ratio_weight: bool = True
    min_ratio: float = 0.05
    scale_sigma: float = 0.5
    distinct_places: bool = False
    skip_tracked: bool = True
    max_fixed_fraction: float = 0.2
    fixed_relative_std: float = 0.25

    @property
    def name(self) -> str:
        detectors = "+".join(dict.fromkeys(d for d, _ in self.detectors))
        return f"{detectors}/{self.descriptor}-affine" + ("+distinct" if self.distinct_places else "")


@dataclass
class RegionSet:
    """The described regions of one image."""

    regions: list[Region]
    patches: list[Patch]
    descriptors: np.ndarray  # (n, d), unit rows
    centres: np.ndarray  # (n, 2)
    frames: np.ndarray  # (n, 3, 3) image_T_patch
    diagonal: float = float("nan")  # of the image, pixels: the tolerances are fractions of it

    def __len__(self) -> int:
        return len(self.regions)


@dataclass
class _Keyframe:
    place: Hashable
    segment: int
    regions: RegionSet
    learned: np.ndarray  # bool per region: in the database
    track_length: np.ndarray  # consecutive images each region has been found in so far
    diagonal: float  # of the image, pixels
    track: np.ndarray  # per region: id of its track (the chain of links to the images before)
    shared_with: list[set[Hashable]] = field(init=False)  # per region: the other places it verified in

    def __post_init__(self) -> None:
        self.shared_with = [set() for _ in range(len(self.regions))]


def _rescaled(region: Region, patch: Patch, factor: int) -> tuple[Region, Patch]:
    """A region found on the image upsampled by ``factor``, in the original image's pixels."""
    down = np.diag([1.0 / factor, 1.0 / factor, 1.0])
    r = replace(region, center=region.center / factor, shape=region.shape / factor**2,
                scale=region.scale / factor)  # fmt: skip
    return r, replace(patch, image_T_patch=down @ patch.image_T_patch)


class KeyframeRecognizer:
    """Salient-region place recognizer: keyframe retrieval, then affine spatial verification.

    Parameters
    ----------
    config : KeyframeRecognizerConfig, optional
    """

    def __init__(self, config: KeyframeRecognizerConfig | None = None) -> None:
        self.config = config or KeyframeRecognizerConfig()
        if self.config.descriptor not in ("sift", "patch"):
            raise ValueError(f"descriptor must be 'sift' or 'patch', got {self.config.descriptor!r}")
        if not self.config.scale_sigma >= 0:
            raise ValueError(f"scale_sigma must be >= 0, got {self.config.scale_sigma!r}")
        if not 0 < self.config.min_ratio <= 1:
            raise ValueError(f"min_ratio must be in (0, 1], got {self.config.min_ratio!r}")
        if not 0 <= self.config.max_fixed_fraction <= 1:
            raise ValueError(f"max_fixed_fraction must be in [0, 1], got {self.config.max_fixed_fraction!r}")
        if not self.config.fixed_relative_std > 0:
            raise ValueError(f"fixed_relative_std must be > 0, got {self.config.fixed_relative_std!r}")
        self.name = self.config.name
        self.database = LocationDatabase(descriptor=self.config.descriptor)
        self.keyframes: list[_Keyframe] = []
        self.owner: list[tuple[int, int]] = []  # per landmark: (keyframe, region index)
        self._place_ids: dict[Hashable, int] = {}  # place -> column of ``_nearest_by_place``
        self._landmark_place: list[int] = []  # per landmark: its place's id
        self._adjacent: dict[Hashable, set[Hashable]] = defaultdict(set)
        self._keyframes_of: dict[Hashable, list[int]] = defaultdict(list)
        self._segment = 0
        self._continues = False  # the next image follows the last one
        self._track_end: list[int] = []  # per track: the last keyframe it reaches
        self._fixed: np.ndarray | None = None

    # -- the image side ------------------------------------------------------------------------
    def describe(self, image: np.ndarray) -> RegionSet:
        """Regions of every configured detector, normalized patches and unit descriptors.

        The detectors (one per image scale) run on two threads
        (:func:`landmarks.recognition.multiscale.detect_at_scales`), and the descriptors of two
        halves of the patches: the same regions and descriptors as one after another.
        """
        grey = to_grey(image)
        fixed = self._fixed if self._fixed is not None and self._fixed.shape == grey.shape else None
        regions: list[Region] = []
        patches: list[Patch] = []
        detected = detect_at_scales(grey, self.config.detectors, self.config.kadir_brady)
        for (_, factor), (found, extracted) in zip(self.config.detectors, detected, strict=True):
            for r, p in zip(found, extracted, strict=True):
                if patch_contrast(p.pixels) < self.config.min_patch_contrast:
                    continue
                if factor != 1:
                    r, p = _rescaled(r, p, factor)
                if fixed is not None and fixed_fraction(p, fixed) > self.config.max_fixed_fraction:
                    continue
                regions.append(r)
                patches.append(p)
        # the descriptors of two halves of the patches on two threads (the SIFT kernel and OpenCV's
        # blur release the GIL)
        pixels = [p.pixels for p in patches]
        half = (len(pixels) + 1) // 2
        halves = [(pixels[:half], self.config.descriptor), (pixels[half:], self.config.descriptor)]
        desc = np.vstack(map_in_threads(describe_patches, halves))
        centres = np.array([r.center for r in regions], dtype=float).reshape(-1, 2)
        frames = np.array([p.image_T_patch for p in patches], dtype=float).reshape(-1, 3, 3)
        return RegionSet(regions, patches, desc, centres, frames, float(np.hypot(*grey.shape[:2])))

    def fit(self, images: Sequence[np.ndarray]) -> None:
        """Find the camera's fixed pixels in ``images`` (frames of the walks to be learned; no labels).

        Needs ``MIN_FIXED_IMAGES`` images of one size; with fewer, or sizes that differ, no pixel
        is taken for the camera's and every region is kept.  Call it before :meth:`add`: images
        added before keep the regions they were described with.
        """
        cfg = self.config
        self._fixed = camera_pixels(images, cfg.fixed_relative_std) if cfg.max_fixed_fraction < 1.0 else None

    # -- learning ------------------------------------------------------------------------------
    def end_segment(self) -> None:
        """The next image does not follow the last one: no links, no neighbours across the gap
        (``distinct_places``'s adjacent places still span it: see the config)."""
        self._continues = False
        self._segment += 1

    def add(self, image: np.ndarray, place: Hashable, *, described: RegionSet | None = None) -> None:
        """Add the next image of the walk, showing ``place`` (``described``: its :meth:`describe`,
        when the caller has it already)."""
        rs = self.describe(image) if described is None else described
        n = len(rs)
        diagonal = rs.diagonal
        k = len(self.keyframes)
        tracks = np.arange(len(self._track_end), len(self._track_end) + n)
        self._track_end.extend([k] * n)
        kf = _Keyframe(place, self._segment, rs, np.zeros(n, bool), np.ones(n, int), diagonal, tracks)
        for other in self.keyframes[max(0, k - self.config.neighbour_keyframes) :]:
            if other.place != place:  # the walk went between them: their views overlap
                self._adjacent[place].add(other.place)
                self._adjacent[other.place].add(place)
        self._place_ids.setdefault(place, len(self._place_ids))
        self._keyframes_of[place].append(k)
        self.keyframes.append(kf)
        if self.config.split_shared_regions:
            self._find_shared_regions(k, diagonal)
        if self._continues and (self.config.min_views > 1 or self.config.skip_tracked):
            prev = self.keyframes[k - 1]
            for i, j in self._consistent_matches(prev.regions, rs, np.arange(n), diagonal):
                kf.track_length[j] = max(kf.track_length[j], prev.track_length[i] + 1)
                if kf.track_length[j] >= self.config.min_views:
                    self._learn(k - 1, i)
                kf.track[j] = prev.track[i]  # matches are mutual: one link per region
                self._track_end[prev.track[i]] = k
        for j in range(n):
            if kf.track_length[j] >= self.config.min_views:
                self._learn(k, j)
        self._continues = True

    def _consistent_matches(
        self, a: RegionSet, b: RegionSet, rows_b: np.ndarray, diagonal: float
    ) -> np.ndarray:
        """Matches ``(i, j)`` of a's regions to b's regions ``rows_b`` in one arrangement."""
        c = self.config
        m = mutual_ratio_matches(a.descriptors, b.descriptors[rows_b], c.ratio, b.centres[rows_b],
                                 c.distinct_radius * diagonal)  # fmt: skip
        m[:, 1] = rows_b[m[:, 1]]
        ok = affine_consistent(a.centres, a.frames, b.centres, b.frames, m, c.tolerance * diagonal,
                               c.max_scale_change, c.models)  # fmt: skip
        return m[ok]

    def _find_shared_regions(self, k: int, diagonal: float) -> None:
        """Record which regions keyframe ``k`` shares, verified, with other places' keyframes.

        Only keyframes of other segments count: within one stretch of walk a match to a place
        seen earlier may be a revisit, the very thing to be recognized, not a look-alike.
        """
        kf = self.keyframes[k]
        elsewhere = np.array([o.place != kf.place and o.segment != kf.segment for o in self.keyframes])
        if not self.owner or not elsewhere.any():
            return
        mask = elsewhere[np.array([owner for owner, _ in self.owner])]
        if not mask.any():
            return
        votes: dict[int, set[int]] = defaultdict(set)
        for hit in self.database.query(kf.regions.descriptors, min_similarity=-np.inf,
                                       top_k=self.config.top_k, allowed=mask):  # fmt: skip
            votes[self.owner[hit.landmark_index][0]].add(hit.query_index)
        # Retrieval and the ratio test run from the newer image only, so the relation depends a
        # little on the order images come in (a verification in both directions would double
        # the cost of learning).
        for o in sorted(votes, key=lambda o: (-len(votes[o]), o))[: self.config.candidates]:
            other = self.keyframes[o]
            matches = self._consistent_matches(kf.regions, other.regions, np.flatnonzero(other.learned),
                                               diagonal)  # fmt: skip
            for j, i in matches:
                kf.shared_with[j].add(other.place)
                other.shared_with[i].add(kf.place)

    def _learn(self, k: int, i: int) -> None:
        kf = self.keyframes[k]
        if kf.learned[i]:
            return
        kf.learned[i] = True
        rs = kf.regions
        self.database.add(Landmark(id=len(self.database), keyframe=k, region=rs.regions[i],
                                   patch=rs.patches[i], descriptors=rs.descriptors[i][None],
                                   place=str(kf.place)))  # fmt: skip
        self.owner.append((k, i))
        self._landmark_place.append(self._place_ids[kf.place])

    # -- recognition ---------------------------------------------------------------------------
    def verify(self, query: RegionSet, k: int, diagonal: float) -> np.ndarray:
        """Verified matches ``(query region, region)`` to keyframe ``k``'s learned regions."""
        kf = self.keyframes[k]
        return self._consistent_matches(query, kf.regions, np.flatnonzero(kf.learned), diagonal)

    def support(self, k: int, matches: np.ndarray, query: RegionSet, diagonal: float | None = None,
                nearest_by_place: np.ndarray | None = None) -> float:  # fmt: skip
        """What verified ``matches`` of ``query``'s regions to keyframe ``k`` say for its place.

        One per match; with ``ratio_weight`` ``ln(1 / r)`` for a match of Lowe ratio ``r``
        among the keyframe's learned regions (``diagonal``, of the query image, sets the distinct
        second neighbour's radius as in :meth:`verify`; default the keyframe's); with
        ``split_shared_regions`` times ``1 / (n + 1)`` for a match to a region that also verified
        in ``n`` other places; with ``scale_sigma`` times ``exp(-ln(s)^2 / (2 scale_sigma^2))``
        for a match whose regions differ in scale by ``s``; with ``distinct_places`` 0 for a
        match whose query region is as close to a learned region of another, non-adjacent place
        (``nearest_by_place``, shape (len(query), places): every query region's distance to each
        place's nearest learned region, :meth:`nearest_by_place` of all of them; default over the
        whole map).
        """
        cfg = self.config
        weight = np.ones(len(matches))
        if cfg.distinct_places and len(matches):
            weight *= self._distinct(k, matches, query, nearest_by_place)
        if cfg.ratio_weight and len(matches):
            kf = self.keyframes[k]
            rows = np.flatnonzero(kf.learned)  # verify matched among these
            radius = cfg.distinct_radius * (kf.diagonal if diagonal is None else diagonal)
            pos = np.minimum(np.searchsorted(rows, matches[:, 1]), max(len(rows) - 1, 0))
            if not len(rows) or not np.array_equal(rows[pos], matches[:, 1]):
                raise ValueError(f"matches name regions keyframe {k} did not learn: pass what verify() gave")
            pairs = np.stack([matches[:, 0], pos], axis=1)
            r = lowe_ratios(query.descriptors, kf.regions.descriptors[rows], pairs, kf.regions.centres[rows],
                            radius)  # fmt: skip
            weight *= np.log(1.0 / np.maximum(r, cfg.min_ratio))
        if cfg.split_shared_regions:
            shared = self.keyframes[k].shared_with
            weight /= 1.0 + np.array([len(shared[i]) for i in matches[:, 1]], dtype=float)
        if cfg.scale_sigma > 0 and len(matches):
            change = np.log(
                affine_scale(query.frames[matches[:, 0]])
                / affine_scale(self.keyframes[k].regions.frames[matches[:, 1]])
            )
            weight *= np.exp(-0.5 * (change / cfg.scale_sigma) ** 2)
        return float(weight.sum())

    def nearest_by_place(self, query: RegionSet, rows: np.ndarray,
                         allowed: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """Descriptor distance from query regions to each place's nearest learned region.

        Parameters
        ----------
        query : RegionSet
        rows : ndarray of int
            The query regions asked about.
        allowed : ndarray of bool, optional
            Per landmark: whether it counts (the query's mask); default all.

        Returns
        -------
        ndarray, shape (len(rows), places)
            Columns in the order places were first added; inf for a place without (allowed)
            learned regions.
        """
        if self.database.num_rows != len(self.owner):  # ``_learn`` adds one row per landmark
            raise RuntimeError("the recognizer's database holds other rows than its own landmarks")
        place = np.asarray(self._landmark_place, dtype=int)
        keep = np.flatnonzero(np.ones(len(place), bool) if allowed is None else allowed)
        rows = np.asarray(rows, dtype=int)
        return nearest_by_group(query.descriptors[rows], self.database.descriptors[keep], place[keep],
                                len(self._place_ids))  # fmt: skip

    def _distinct(self, k: int, matches: np.ndarray, query: RegionSet, near: np.ndarray | None) -> np.ndarray:
        """1 for each match whose query region is closer, by more than rounding (``SAME``), to its
        partner than to any learned region of a place other than keyframe ``k``'s and its adjacent
        ones; else 0 (an exact look-alike ties)."""
        kf = self.keyframes[k]
        if near is None:
            near = self.nearest_by_place(query, matches[:, 0])
        elif near.shape != (len(query), len(self._place_ids)):
            raise ValueError(f"nearest_by_place of shape {near.shape}: need one row per query region "
                             f"and one column per place, {(len(query), len(self._place_ids))}")  # fmt: skip
        else:
            near = near[matches[:, 0]]
        near = np.array(near, dtype=float)  # a copy: the caller's rows serve other keyframes too
        near[:, [self._place_ids[p] for p in {kf.place} | self._adjacent[kf.place]]] = np.inf
        rival = near.min(axis=1)  # the keyframe's own place is a column: never empty
        a, b = query.descriptors[matches[:, 0]], kf.regions.descriptors[matches[:, 1]]
        own = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * np.einsum("ij,ij->i", a, b)))
        # the two distances come from different products: equal rows may differ by rounding
        return (own + SAME < rival).astype(float)

    def _untracked(self, k: int, regions: np.ndarray, allowed: Callable[[Hashable], bool]) -> np.ndarray:
        """Per region of keyframe ``k``: False when the last keyframe its track reaches is one ``allowed``
        refuses (in a walk: the recent frames, all of them after the allowed ones)."""
        end = np.array([self._track_end[t] for t in self.keyframes[k].track[regions]], dtype=int)
        refused = {e: not allowed(self.keyframes[e].place) for e in np.unique(end)}
        return np.array([not refused[e] for e in end], dtype=bool)

    def _neighbours(self, a: int, b: int) -> bool:
        ka, kb = self.keyframes[a], self.keyframes[b]
        return ka.segment == kb.segment and abs(a - b) <= self.config.neighbour_keyframes

    def scores(self, described: RegionSet, places: Sequence[Hashable]) -> np.ndarray:
        """The support ``described`` (a query's :meth:`describe`) gives each of ``places``: every
        keyframe of the place verified directly, without the retrieval step; 0 for a place the
        map does not hold.  What :mod:`landmarks.recognition.walk` compares a query with its own
        recent past by."""
        out = np.zeros(len(places))
        for i, p in enumerate(places):
            for k in self._keyframes_of.get(p, ()):
                out[i] += self.support(k, self.verify(described, k, described.diagonal), described,
                                       described.diagonal)  # fmt: skip
        return out

    def query(self, image: np.ndarray, allowed: Callable[[Hashable], bool] | None = None, *,
              described: RegionSet | None = None) -> PlaceAnswer:  # fmt: skip
        """Which learned place ``image`` shows (``described``: its :meth:`describe`, if at hand).

        ``place=None`` when no keyframe verifies.  The score is the best place's lead over the
        best independent rival; when the (allowed) map holds no place independent of the
        winner, as early in a walk, over the runner-up, and 0 in a map of one place.
        """
        cfg = self.config
        rs = self.describe(image) if described is None else described
        evidence: dict = {"regions": len(rs), "landmarks": len(self.database)}
        if not len(self.database) or not len(rs):
            return PlaceAnswer(None, 0.0, [], evidence)
        mask = None
        if allowed is not None:
            ok = {p: bool(allowed(p)) for p in {kf.place for kf in self.keyframes}}
            mask = np.array([ok[self.keyframes[k].place] for k, _ in self.owner])
            if not mask.any():
                return PlaceAnswer(None, 0.0, [], evidence)
        votes: dict[int, set[int]] = defaultdict(set)
        for hit in self.database.query(rs.descriptors, min_similarity=-np.inf, top_k=cfg.top_k, allowed=mask):
            votes[self.owner[hit.landmark_index][0]].add(hit.query_index)
        candidates = sorted(votes, key=lambda k: (-len(votes[k]), k))[: cfg.candidates]
        diagonal = rs.diagonal
        verified = {k: self.verify(rs, k, diagonal) for k in candidates}
        if cfg.skip_tracked and allowed is not None:
            verified = {k: m[self._untracked(k, m[:, 1], allowed)] for k, m in verified.items()}
        near = None
        if cfg.distinct_places:  # only the regions that verified somewhere need their rivals
            used = np.unique(np.concatenate([m[:, 0] for m in verified.values()] + [np.zeros(0, int)]))
            near = np.full((len(rs), len(self._place_ids)), np.inf)
            near[used] = self.nearest_by_place(rs, used, mask)
        support = {k: self.support(k, verified[k], rs, diagonal, near) for k in candidates}
        keyframes_of: dict[Hashable, list[int]] = defaultdict(list)
        for k in candidates:
            keyframes_of[self.keyframes[k].place].append(k)
        by_place = {p: sum(support[k] for k in ks) for p, ks in keyframes_of.items()}
        ranked = sorted(by_place.items(), key=lambda kv: -kv[1])
        evidence.update(candidates=len(candidates), support={str(p): n for p, n in ranked})
        if not ranked or ranked[0][1] == 0:
            return PlaceAnswer(None, 0.0, [(p, float(n)) for p, n in ranked], evidence)
        place, best = ranked[0]
        winners = [k for k in keyframes_of[place] if support[k] > 0]

        rival = self._rival(winners, ranked, allowed)
        margin = float(best - rival)
        evidence.update(best=best, rival=rival,
                        frame=max(winners, key=lambda k: support[k]))  # fmt: skip
        evidence["recognized"] = best >= cfg.min_support and margin >= cfg.min_margin
        return PlaceAnswer(place, margin, [(p, float(n)) for p, n in ranked], evidence)

    def _rival(self, winners: list[int], ranked: list[tuple[Hashable, float]],
               allowed: Callable[[Hashable], bool] | None) -> float:  # fmt: skip
        """The support the winner's lead is measured against.

        The best place independent of the winner (none of its keyframes among the winners'
        neighbours in the walk: adjacent views share what they see).  When the (allowed) map
        holds no independent place, as early in a walk, a lead over no alternative would be the
        whole support -- a real walk's most confident false answers were such
        (docs/results/loops.md) -- so the runner-up counts, neighbour or not; a map of one
        place gives no lead.
        """
        place = ranked[0][0]
        reach = self.config.neighbour_keyframes
        near = {k for w in winners for k in range(max(0, w - reach), min(len(self.keyframes), w + reach + 1))
                if self._neighbours(w, k)}  # fmt: skip
        neighbour: dict[Hashable, bool] = {}  # every other place of the map: next to a winner?
        for k, kf in enumerate(self.keyframes):
            if kf.place != place and (allowed is None or allowed(kf.place)):
                neighbour[kf.place] = neighbour.get(kf.place, False) or k in near
        if not neighbour:
            return ranked[0][1]
        if all(neighbour.values()):
            return ranked[1][1] if len(ranked) > 1 else 0.0
        return next((n for p, n in ranked[1:] if not neighbour[p]), 0.0)
