"""Place recognition with salient-patch landmarks: learn from a walk, answer "which place is this?".

The location database of seed 001 (Fraundorfer, Bischof and Ober's natural salient patches,
Sec. 4) and seed 000 (Kadir–Brady salient regions with Gabor descriptors, Sec. 3.3-4.4), as a
recognizer that an evaluation (``slam loops``) or a user can feed images:

- :meth:`PatchRecognizer.add` takes the images of a walk in order, each labelled with its place.
  A region becomes a landmark once it is found again in ``min_views`` consecutive images (seed
  001's experiment: "they have to be found in two consecutive frames"; seed 000: three): mutual
  best descriptor matches between consecutive images, confirmed by the patch matcher.
- :meth:`PatchRecognizer.query` detects and describes the regions of a new image, looks up
  tentative matches in the :class:`~landmarks.database.LocationDatabase`, ranks places by the
  similarity of their tentative matches, verifies the best few region by region with iterative
  homography refinement (:func:`~landmarks.verify.verify_match`), and decides with seed 001's
  criterion -- "the number of corresponding regions and the achieved average cross-correlation
  value of the interest points within the matched regions" (:func:`~landmarks.location.decide_location`).

The answer's ``score`` is the verified evidence of the chosen place beyond the runner-up's
(``regions * mean NCC`` of the best minus that of the second), so that a threshold on it trades
recognized queries for precision.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from landmarks.classify import descriptor_similarities
from landmarks.database import LocationDatabase
from landmarks.image import grey as to_grey
from landmarks.patch_descriptor import describe_patches, patch_contrast
from landmarks.recognition.place import PlaceAnswer
from landmarks.types import Landmark, Patch, Region
from landmarks.verify import MatchResult, VerifyParams, verify_match

# landmarks each query region votes with in a walk's profile (PatchRecognizer.scores): enough
# to reach past the recent frames, which hold a region's most similar landmarks
WALK_TOP_K = 10


@dataclass(frozen=True)
class PatchRecognizerConfig:
    """Settings of :class:`PatchRecognizer`; the defaults are seed 001's method.

    Attributes
    ----------
    detector : {"mst-laf", "kadir-brady"}
        Region detector (:func:`landmarks.detect_regions`).
    descriptor : {"patch", "gabor"}
        Descriptor of the database search (:func:`landmarks.describe_regions`).
    min_views : int
        Consecutive images a region must be found in before it is learned (seed 001: 2).
    link_similarity : float
        Similarity of a region's descriptor to its counterpart in the next image (mutual best).
    min_similarity : float
        T_A of seed 001: similarity a query region needs to a landmark for a tentative match.
    place_ratio : float
        A query region votes for its most similar landmark's place only when its distance
        (``1 - similarity``) is at most this fraction of the distance to the most similar landmark
        at any other place (Lowe's ratio test, applied between places).
    top_k : int
        Landmarks looked up per query region (the ratio test needs one at another place).
    max_places : int
        Candidate places verified per query, best tentative evidence first.
    min_patch_contrast : float
        Regions whose normalized patch is flatter than this are dropped (nothing to correlate).
    verify : VerifyParams
        The patch matcher's settings.
    min_evidence : float
        A recognized place needs this much evidence: votes, plus one more for each vote the
        patch matcher verified.
    min_margin : float
        ... and this much more than the runner-up place; the margin is the answer's score.
    """

    detector: str = "mst-laf"
    descriptor: str = "patch"
    min_views: int = 2
    link_similarity: float = 0.8
    min_similarity: float = 0.7
    place_ratio: float = 0.8
    top_k: int = 10
    max_places: int = 3
    min_evidence: float = 3.0
    min_margin: float = 2.0
    min_patch_contrast: float = 4.0
    verify: VerifyParams = field(default_factory=VerifyParams)

    @property
    def name(self) -> str:
        return f"{self.detector}/{self.descriptor}"


@dataclass
class _Sighting:
    """One view of a tracked region; ``anchor_to_image`` maps the track's first patch into it."""

    view: int
    place: Hashable
    region: Region
    descriptor: np.ndarray
    patch: Patch
    anchor_to_image: np.ndarray


@dataclass
class _View:
    """The described regions of one added image."""

    image: np.ndarray
    place: Hashable
    regions: list[Region]
    patches: list[Patch]
    descriptors: np.ndarray
    track: list[int]  # per region: index into the recognizer's open tracks, or -1


class PatchRecognizer:
    """Salient-patch place recognizer (seed 001 by default; seed 000 with kadir-brady/gabor).

    Parameters
    ----------
    config : PatchRecognizerConfig, optional
    """

    def __init__(self, config: PatchRecognizerConfig | None = None) -> None:
        self.config = config or PatchRecognizerConfig()
        self.name = self.config.name
        self.database = LocationDatabase(descriptor=self.config.descriptor)
        self.seen_at: list[list[Hashable]] = []  # per landmark: the places of its views
        self.track_of: list[int] = []  # per landmark: the region track it was learned from
        self._previous: _View | None = None
        self._tracks: list[list[_Sighting]] = []  # regions followed through consecutive images
        self._views_added = 0

    # -- the image side ------------------------------------------------------------------------
    def describe(self, image: np.ndarray) -> tuple[list[Region], list[Patch], np.ndarray]:
        """Regions, normalized patches and descriptors of an image (flat patches dropped)."""
        from landmarks import describe_regions, detect_regions, extract_patches

        grey = to_grey(image)
        regions = detect_regions(grey, self.config.detector)
        patches = extract_patches(grey, regions)
        keep = [
            i for i, p in enumerate(patches) if patch_contrast(p.pixels) >= self.config.min_patch_contrast
        ]
        regions = [regions[i] for i in keep]
        patches = [patches[i] for i in keep]
        if self.config.descriptor == "gabor":
            return regions, patches, describe_regions(grey, regions, "gabor")
        return regions, patches, describe_patches([p.pixels for p in patches], self.config.descriptor)

    def fit(self, images: Sequence[np.ndarray]) -> None:
        """Unsupervised set-up from the map's images: seed 000's Gabor distance scales.

        The "patch" descriptor needs none (its similarity is the NCC itself).
        """
        if self.config.descriptor != "gabor":
            return
        from landmarks.gabor import fit_alphas

        rows = [self.describe(im)[2] for im in images]
        rows = [r for r in rows if len(r)]
        if not rows:
            raise ValueError("no regions in the images given to fit the Gabor distance scales")
        self.database.alphas = fit_alphas(np.vstack(rows))

    def _similarities(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return descriptor_similarities(a, b, self.config.descriptor, self.database.alphas)

    # -- learning ------------------------------------------------------------------------------
    def end_segment(self) -> None:
        """The next image does not follow the last one (a gap in the walk): no links across it."""
        self._previous = None

    def add(self, image: np.ndarray, place: Hashable, *, described: tuple | None = None) -> None:
        """Add the next image of the walk, showing ``place``; learns the landmarks it completes
        (``described``: its :meth:`describe`, when the caller has it already)."""
        if self.config.descriptor == "gabor" and self.database.alphas is None:
            self.fit([image])
        grey = to_grey(image)
        regions, patches, desc = self.describe(grey) if described is None else described
        view = _View(grey, place, regions, patches, desc, [-1] * len(regions))
        prev = self._previous
        if prev is not None and len(prev.regions) and len(regions):
            for i, j, link in self._links(prev, view):
                t = prev.track[i]
                if t < 0:
                    t = len(self._tracks)
                    p = prev.patches[i]
                    first = _Sighting(self._views_added - 1, prev.place, prev.regions[i],
                                      prev.descriptors[i], p, p.image_T_patch)  # fmt: skip
                    self._tracks.append([first])
                    prev.track[i] = t
                # anchor patch -> previous image -> previous region's patch -> this image
                last = self._tracks[t][-1]
                a_here = link @ np.linalg.inv(last.patch.image_T_patch) @ last.anchor_to_image
                self._tracks[t].append(
                    _Sighting(self._views_added, place, regions[j], desc[j], patches[j], a_here)
                )
                view.track[j] = t
                if len(self._tracks[t]) >= self.config.min_views:
                    # every run of min_views consecutive views is a landmark: a query is placed
                    # by the views it resembles most, not by where its region was first seen
                    self._learn(self._tracks[t][-self.config.min_views :], t)
        if self.config.min_views <= 1:
            for j in range(len(regions)):
                sighting = _Sighting(self._views_added, place, regions[j], desc[j], patches[j],
                                     patches[j].image_T_patch)  # fmt: skip
                self._tracks.append([sighting])
                self._learn([sighting], len(self._tracks) - 1)
        self._previous = view
        self._views_added += 1

    def _links(self, a: _View, b: _View) -> list[tuple[int, int, np.ndarray]]:
        """Mutual best matches between consecutive images, confirmed by the patch matcher, with
        the verified map from region ``i``'s patch into image ``b``."""
        sim = self._similarities(a.descriptors, b.descriptors)
        best_b, best_a = sim.argmax(axis=1), sim.argmax(axis=0)
        links = []
        for i, j in enumerate(best_b):
            if best_a[j] != i or sim[i, j] < self.config.link_similarity:
                continue
            result = verify_match(
                a.patches[i].pixels, b.image, b.patches[j].image_T_patch, self.config.verify
            )
            if result.verified:
                links.append((i, int(j), result.homography))
        return links

    def _learn(self, track: list[_Sighting], track_id: int) -> int:
        first = track[0]
        # Row r's map from the anchor patch into the patch frame of the region it describes: a
        # query region matching row r starts the patch matcher from its frame composed with it.
        first_to_anchor = np.linalg.inv(first.anchor_to_image) @ first.patch.image_T_patch
        transforms = [
            np.linalg.inv(t.patch.image_T_patch) @ t.anchor_to_image @ first_to_anchor for t in track
        ]
        lm = Landmark(
            id=len(self.database),
            keyframe=first.view,
            region=first.region,
            patch=first.patch,
            descriptors=np.stack([t.descriptor for t in track]),
            view_transforms=np.stack(transforms),
            place=str(first.place),
        )
        self.seen_at.append(list(dict.fromkeys(t.place for t in track)))
        self.track_of.append(track_id)
        return self.database.add(lm)

    # -- recognition ---------------------------------------------------------------------------
    def scores(self, described: tuple, places: Sequence[Hashable]) -> np.ndarray:
        """Per place, how many of the query's regions (``described``, its :meth:`describe`) have a
        landmark seen there among their ``WALK_TOP_K`` most similar ones, at ``min_similarity``
        or more: the votes of :meth:`query` without its ratio test between places, which along
        a walk would give every vote to the frames just before (what
        :mod:`landmarks.recognition.walk` compares a query with its recent past by)."""
        desc = described[2]
        out = np.zeros(len(places))
        if not len(self.database) or not len(desc):
            return out
        column = {p: i for i, p in enumerate(places)}
        voted: set[tuple[int, int]] = set()
        for m in self.database.query(desc, min_similarity=self.config.min_similarity, top_k=WALK_TOP_K):
            for p in self.seen_at[m.landmark_index]:
                if p in column and (m.query_index, column[p]) not in voted:
                    voted.add((m.query_index, column[p]))
                    out[column[p]] += 1.0
        return out

    def query(self, image: np.ndarray, allowed: Callable[[Hashable], bool] | None = None, *,
              described: tuple | None = None) -> PlaceAnswer:  # fmt: skip
        """Which learned place ``image`` shows, with its evidence; ``place=None`` if there is none
        (``described``: its :meth:`describe`, if at hand).

        A query region votes for the places where its most similar landmark was seen, when that
        landmark is clearly closer than the most similar one seen only elsewhere (a ratio test
        between places: a region that resembles two places -- a door -- proves nothing).  The
        best few places' votes are checked by the patch matcher; a verified vote counts twice.
        The score is the winner's evidence beyond the best place whose votes come from other
        landmarks (neighbouring views of the winner share its landmarks: no independent rival).
        """
        cfg = self.config
        grey = to_grey(image)
        regions, patches, desc = self.describe(grey) if described is None else described
        evidence: dict = {"regions": len(regions), "landmarks": len(self.database)}
        if not len(self.database) or not len(desc):
            return PlaceAnswer(None, 0.0, [], evidence)
        seen = self.seen_at
        if allowed is not None:
            ok = {p: bool(allowed(p)) for p in {p for ps in seen for p in ps}}
            seen = [[p for p in ps if ok[p]] for ps in seen]
        mask = np.array([bool(ps) for ps in seen])
        if not mask.any():
            return PlaceAnswer(None, 0.0, [], evidence)
        matches = self.database.query(desc, min_similarity=-np.inf, top_k=cfg.top_k, allowed=mask)
        by_query: dict[int, list] = defaultdict(list)
        for m in matches:
            by_query[m.query_index].append(m)
        votes: dict[Hashable, list] = defaultdict(list)
        for ms in by_query.values():
            ms.sort(key=lambda m: -m.similarity)
            best = ms[0]
            if best.similarity < cfg.min_similarity:
                continue
            here, track = set(seen[best.landmark_index]), self.track_of[best.landmark_index]
            other = next((m.similarity for m in ms if self.track_of[m.landmark_index] != track
                          and here.isdisjoint(seen[m.landmark_index])), None)  # fmt: skip
            if other is None or (1.0 - best.similarity) <= cfg.place_ratio * (1.0 - other):
                for p in here:
                    votes[p].append(best)

        def strength(p: Hashable) -> tuple[float, float]:
            return (len(votes[p]) + verified.get(p, 0), sum(m.similarity for m in votes[p]))

        verified: dict[Hashable, int] = {}
        for p in sorted(votes, key=strength, reverse=True)[: cfg.max_places]:
            verified[p] = len(self._verify(grey, patches, votes[p]))
        ranked = sorted(votes, key=strength, reverse=True)
        evidence.update(
            tentative=len({(m.query_index, m.landmark_index) for v in votes.values() for m in v}),
            votes={str(p): len(v) for p, v in votes.items()},
            verified={str(p): n for p, n in verified.items()},
        )
        if not ranked:
            return PlaceAnswer(None, 0.0, [], evidence)
        place = ranked[0]
        best_score = strength(place)[0]
        used = {m.landmark_index for m in votes[place]}
        rival = next((p for p in ranked[1:] if used.isdisjoint(m.landmark_index for m in votes[p])), None)
        margin = best_score - (strength(rival)[0] if rival is not None else 0.0)
        evidence["recognized"] = best_score >= cfg.min_evidence and margin >= cfg.min_margin
        ranking = [(p, strength(p)[0]) for p in ranked]
        return PlaceAnswer(place, float(margin), ranking, evidence)

    def _verify(self, image: np.ndarray, patches: list[Patch], matches: list) -> list[MatchResult]:
        """Verify the tentative matches at one place: one result per distinct query region."""
        out, used = [], set()
        for m in matches:
            if m.query_index in used:
                continue
            lm = self.database.landmarks[m.landmark_index]
            start = patches[m.query_index].image_T_patch @ lm.view_transforms[m.view]
            result = verify_match(lm.patch.pixels, image, start, self.config.verify)
            if result.verified:
                used.add(m.query_index)
                out.append(result)
        return out
