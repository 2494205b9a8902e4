"""The reliability test: a landmark is learned only once re-found in subsequent views.

Seed 000 (Kadir–Brady salient regions with Gabor descriptors), sec. 3.3 and 4.3: "a landmark is
learned only if it is visible in three subsequent images of the image sequences of the moving
robot" -- ``min_views = 3`` consecutive views, the first included.  Regions are linked between
consecutive views by the minimum Gabor distance (mutual nearest neighbours closer than
``max_distance``), and chains of links are the tracks.

Seed 000's conclusion announces a geometric check on top of the texture match: "estimate the
trifocal geometry of three subsequent views and check if landmark candidates fulfill the
trifocal constraints".  :func:`reliable_tracks` takes it as a callable (:data:`TrifocalCheck`):
every triple of consecutive views of a track is checked, in one call per view triple for all
tracks through it, and a track is reliable when ``min_views`` consecutive views of it pass.  The
callable receives region indices, so that it can look up whatever it needs (region centres,
verified interior points, the keyframes' poses).  ``landmarks.trifocal_check.centre_check(centres,
K=K, poses=poses)`` builds one on the region centres of every view::

    hook = centre_check([np.array([r.center for r in rs]) for rs in regions_per_view], K=K, poses=poses)
    learned = reliable_tracks(descriptors, alphas, trifocal_check=hook)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from landmarks.gabor import gabor_distance

__all__ = [
    "RegionTrack",
    "ReliabilityParams",
    "TrifocalCheck",
    "link_views",
    "reliable_tracks",
    "track_views",
]

TrifocalCheck = Callable[[int, np.ndarray], np.ndarray]
"""``check(first_view, regions) -> ok``: ``regions`` (n, 3) holds, for n candidates, their region
indices in views ``first_view``, ``first_view + 1`` and ``first_view + 2``; returns a bool array
(n,), True where the candidate satisfies the trifocal constraints of the three views."""


@dataclass(frozen=True)
class ReliabilityParams:
    """Parameters of the reliability test.

    Attributes
    ----------
    min_views : int
        Consecutive views a region must be found in, the first included (seed 000: three).
    max_distance : float
        Largest Gabor distance of a link between consecutive views: seed 000's largest
        true-match distance (sec. 4.3: 19.98), rounded.
    mutual : bool
        Link only mutual nearest neighbours (a region that is the best match of two regions is
        ambiguous, whichever it belongs to).
    """

    min_views: int = 3
    max_distance: float = 20.0
    mutual: bool = True


@dataclass
class RegionTrack:
    """One region followed through consecutive views.

    Attributes
    ----------
    start : int
        Index of its first view.
    regions : list of int
        Region index in each view from ``start`` on.
    distances : list of float
        Gabor distance of each link (one fewer than ``regions``).
    """

    start: int
    regions: list[int] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)

    @property
    def views(self) -> list[int]:
        return list(range(self.start, self.start + len(self.regions)))


def link_views(
    desc_a: np.ndarray, desc_b: np.ndarray, alphas: np.ndarray, params: ReliabilityParams | None = None
) -> list[tuple[int, int, float]]:
    """Links ``(i, j, distance)`` from the regions of view A to those of view B (minimum distance)."""
    params = params or ReliabilityParams()
    d = gabor_distance(desc_a, desc_b, alphas)
    if d.size == 0:
        return []
    best_b = d.argmin(axis=1)
    best_a = d.argmin(axis=0)
    links = []
    for i, j in enumerate(best_b):
        if d[i, j] <= params.max_distance and (not params.mutual or best_a[j] == i):
            links.append((i, int(j), float(d[i, j])))
    return links


def track_views(
    descriptors: Sequence[np.ndarray], alphas: np.ndarray, params: ReliabilityParams | None = None
) -> list[RegionTrack]:
    """Every chain of links through consecutive views (each region starts or continues one)."""
    params = params or ReliabilityParams()
    tracks: list[RegionTrack] = []
    open_tracks: dict[int, RegionTrack] = {}  # region index in the previous view -> its track
    for v, desc in enumerate(descriptors):
        current: dict[int, RegionTrack] = {}
        if v > 0:
            for i, j, dist in link_views(descriptors[v - 1], desc, alphas, params):
                track = open_tracks[i]
                track.regions.append(j)
                track.distances.append(dist)
                current[j] = track
        for j in range(len(desc)):
            if j not in current:
                track = RegionTrack(v, [j])
                tracks.append(track)
                current[j] = track
        open_tracks = current
    return tracks


def reliable_tracks(
    descriptors: Sequence[np.ndarray],
    alphas: np.ndarray,
    params: ReliabilityParams | None = None,
    *,
    trifocal_check: TrifocalCheck | None = None,
) -> list[RegionTrack]:
    """Tracks found in at least ``min_views`` consecutive views (and passing the trifocal check).

    Parameters
    ----------
    descriptors : sequence of ndarray, shape (n_v, 48)
        Gabor features of the (distinctive) regions of each view, in order.
    alphas : ndarray, shape (48,)
        Normalization of the distance (:func:`landmarks.gabor.fit_alphas`).
    params : ReliabilityParams, optional
    trifocal_check : TrifocalCheck, optional
        Called once per triple of consecutive views with the regions of every track through it;
        a track whose triple fails is cut there, and what remains must still span ``min_views``.

    Returns
    -------
    list of RegionTrack
        The reliable tracks, each cut to its longest run of views that passed.
    """
    params = params or ReliabilityParams()
    if params.min_views < 1:
        raise ValueError(f"min_views must be >= 1, got {params.min_views}")
    tracks = [t for t in track_views(descriptors, alphas, params) if len(t.regions) >= params.min_views]
    if trifocal_check is None or not tracks:
        return tracks
    # ok[t][k]: the triple of views (k, k+1, k+2) of track t passed
    ok = [np.ones(max(0, len(t.regions) - 2), bool) for t in tracks]
    by_triple: dict[int, list[tuple[int, int]]] = {}
    for ti, t in enumerate(tracks):
        for k in range(len(t.regions) - 2):
            by_triple.setdefault(t.start + k, []).append((ti, k))
    for v, members in sorted(by_triple.items()):
        regions = np.array([tracks[ti].regions[k : k + 3] for ti, k in members], np.int64)
        passed = np.asarray(trifocal_check(v, regions), bool).ravel()
        if passed.shape != (len(members),):
            raise ValueError(f"trifocal_check returned shape {passed.shape}, expected ({len(members)},)")
        for (ti, k), p in zip(members, passed, strict=True):
            ok[ti][k] = p
    out = []
    for t, good in zip(tracks, ok, strict=True):
        # longest run of views whose every triple passed: a run of r passing triples spans r + 2
        best, best_start, run, run_start = 0, 0, 0, 0
        for k, g in enumerate(good):
            run, run_start = (run + 1, run_start) if g else (0, k + 1)
            if run > best:
                best, best_start = run, run_start
        span = best + 2 if best else min(2, len(t.regions))
        if span >= params.min_views:
            s = best_start
            out.append(RegionTrack(t.start + s, t.regions[s : s + span], t.distances[s : s + span - 1]))
    return out
