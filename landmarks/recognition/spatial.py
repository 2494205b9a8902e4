"""Spatial verification of region matches between two images through their local affine frames.

Every region carries a local affine frame (seed 001, Fraundorfer, Bischof and Ober's natural salient
patches, Sec. 2.3): the map ``image_T_patch`` from its normalized patch into the image.  One
correspondence of two frames therefore fixes a whole affine map between the images,
``b.image_T_patch @ inv(a.image_T_patch)``, and the matches that this map carries onto their
partners (within a tolerance) support it.  Trying every correspondence as the hypothesis and keeping
the best supported one is the "fast spatial matching" of Philbin et al. (CVPR 2007): no sampling, K
hypotheses for K matches, exact.

A single affine map is only locally right between two views of a corridor (perspective, a
fisheye lens); the tolerance is set wide for that (5 % of the image diagonal), and the supported
set is a count of geometrically consistent matches, not a fitted model.
"""

from __future__ import annotations

import numpy as np

# distances below this are rounding (|a| = |b| = 1): the same descriptor.  Zero for both the
# matcher and lowe_ratios, which compute them from different products, so that they agree
SAME = 1e-6


def nearest_by_group(a: np.ndarray, b: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """Distance from each row of ``a`` to the nearest row of ``b`` in each group.

    Parameters
    ----------
    a, b : ndarray, shape (n, d) and (m, d)
        Unit-norm descriptor rows; distances ``sqrt(2 - 2 a.b)``, 0 below ``SAME`` (the rounding
        of equal rows), as the matcher and :func:`lowe_ratios` see them.
    groups : ndarray of int, shape (m,)
        Group of each row of ``b``, in ``0 .. n_groups - 1``.
    n_groups : int

    Returns
    -------
    ndarray, shape (n, n_groups)
        inf for a group without rows.
    """
    out = np.full((len(a), n_groups), np.inf)
    groups = np.asarray(groups, dtype=int)
    if not len(a) or not len(groups):
        return out
    order = np.argsort(groups, kind="stable")
    ids, starts = np.unique(groups[order], return_index=True)
    out[:, ids] = np.minimum.reduceat(_distances(a, np.asarray(b)[order]), starts, axis=1)
    return out


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * (np.asarray(a, float) @ np.asarray(b, float).T)))
    d[d < SAME] = 0.0
    return d


def _second_nearest(dist: np.ndarray, nearest: np.ndarray, centres_b: np.ndarray | None,
                    distinct_radius: float) -> np.ndarray:  # fmt: skip
    """Per row of ``dist``, the distance to the nearest column other than ``nearest`` (and, with
    centres, other than any column centred within ``distinct_radius`` of it); inf when none."""
    if dist.shape[1] < 2:
        return np.full(len(dist), np.inf)
    if centres_b is not None and distinct_radius > 0:
        # the same structure found by two detectors or at two scales is not a rival match
        # the norm's arithmetic (squares summed in axis order, then the root) on the two
        # coordinates apart: numpy's reduction over an axis of length 2 is most of its time
        dx = centres_b[nearest, 0][:, None] - centres_b[None, :, 0]
        dy = centres_b[nearest, 1][:, None] - centres_b[None, :, 1]
        near = np.sqrt(dx * dx + dy * dy) < distinct_radius
    else:
        near = np.zeros(dist.shape, dtype=bool)
        near[np.arange(len(dist)), nearest] = True
    return np.where(near, np.inf, dist).min(axis=1)


def mutual_ratio_matches(
    a: np.ndarray,
    b: np.ndarray,
    ratio: float = 0.9,
    centres_b: np.ndarray | None = None,
    distinct_radius: float = 0.0,
) -> np.ndarray:
    """Mutual nearest neighbours between unit-norm descriptor rows that pass Lowe's ratio test.

    Parameters
    ----------
    a, b : ndarray, shape (n, d) and (m, d)
        Unit-norm descriptors (e.g. RootSIFT): the Euclidean distance is ``sqrt(2 - 2 a.b)``.
    ratio : float
        A row of ``a`` keeps its nearest row of ``b`` when that is closer than ``ratio`` times
        the second nearest (Lowe, IJCV 2004); 1.0 switches the test off.
    centres_b, distinct_radius : ndarray, shape (m, 2), and float, optional
        With both, the second nearest is sought only among rows of ``b`` centred farther than
        ``distinct_radius`` from the nearest one's centre.

    Returns
    -------
    ndarray of int, shape (k, 2)
        Index pairs ``(i, j)``.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((0, 2), dtype=int)
    dist = _distances(a, b)
    nearest = dist.argmin(axis=1)
    rows = np.arange(len(a))
    keep = dist.argmin(axis=0)[nearest] == rows
    if len(b) > 1:
        second = _second_nearest(dist, nearest, centres_b, distinct_radius)
        keep &= dist[rows, nearest] < ratio * second  # a twin (second 0) is no match
    return np.stack([rows[keep], nearest[keep]], axis=1)


def lowe_ratios(
    a: np.ndarray,
    b: np.ndarray,
    matches: np.ndarray,
    centres_b: np.ndarray | None = None,
    distinct_radius: float = 0.0,
) -> np.ndarray:
    """Lowe's ratio of each match ``(i, j)``: the distance from ``a[i]`` to ``b[j]`` over its
    distance to the second nearest row of ``b``, that second sought as in
    :func:`mutual_ratio_matches` (0 when ``b`` holds no rival, 1 when the rival is as close).

    The smaller the ratio, the less likely the match is one of chance among ``b``'s rows
    (Lowe, IJCV 2004, Fig. 11: the ratio's distributions for correct and incorrect matches).
    """
    matches = np.asarray(matches, dtype=int).reshape(-1, 2)
    if len(matches) == 0:
        return np.zeros(0)
    dist = _distances(np.asarray(a)[matches[:, 0]], b)
    nearest = dist[np.arange(len(matches)), matches[:, 1]]
    second = _second_nearest(dist, matches[:, 1], centres_b, distinct_radius)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(second > 0, nearest / second, 1.0)
    return np.where(np.isfinite(second), r, 0.0)


def affine_consistent(
    centres_a: np.ndarray,
    frames_a: np.ndarray,
    centres_b: np.ndarray,
    frames_b: np.ndarray,
    matches: np.ndarray,
    tolerance: float,
    max_scale_change: float = 2.0,
    models: int = 1,
    min_support: int = 3,
) -> np.ndarray:
    """The largest set of matches that one correspondence's affine map carries onto their partners.

    Parameters
    ----------
    centres_a, centres_b : ndarray, shape (n, 2) and (m, 2)
        Region centres (x, y) in image a and image b.
    frames_a, frames_b : ndarray, shape (n, 3, 3) and (m, 3, 3)
        Their local affine frames ``image_T_patch``.
    matches : ndarray of int, shape (k, 2)
        Tentative correspondences ``(i, j)``.
    tolerance : float
        Pixels (in image b) within which a mapped region centre must land on its partner's.
    max_scale_change : float
        Hypotheses that scale by more than this (or less than its inverse) are not tried: the
        same place is seen at a similar distance.
    models : int
        Affine maps found one after the other, each among the matches the earlier ones left
        unexplained (the walls, floor and ceiling of a corridor move differently).
    min_support : int
        Matches a second or later map needs to count.

    Returns
    -------
    ndarray of bool, shape (k,)
        The matches supported by the chosen maps (all False when there is none).
    """
    matches = np.asarray(matches, dtype=int).reshape(-1, 2)
    if len(matches) == 0:
        return np.zeros(0, dtype=bool)
    fa, fb = frames_a[matches[:, 0]], frames_b[matches[:, 1]]
    centre_a, centre_b = centres_a[matches[:, 0]], centres_b[matches[:, 1]]
    b_T_a = fb @ np.linalg.inv(fa)  # one affine hypothesis per correspondence
    scale = affine_scale(b_T_a)
    plausible = (scale <= max_scale_change) & (scale >= 1.0 / max_scale_change)
    mapped = np.einsum("hij,kj->hki", b_T_a[:, :2, :2], centre_a) + b_T_a[:, None, :2, 2]
    support = np.linalg.norm(mapped - centre_b[None], axis=2) < tolerance
    support &= plausible[:, None]
    chosen = np.zeros(len(matches), dtype=bool)
    for model in range(models):
        counts = (support & ~chosen[None]).sum(axis=1)
        counts[chosen] = 0  # a hypothesis comes from a match not yet explained
        best = int(np.argmax(counts))
        if counts[best] == 0 or (model > 0 and counts[best] < min_support):
            break
        chosen |= support[best]
    return chosen


def affine_scale(transforms: np.ndarray) -> np.ndarray:
    """Linear scale of each 3x3 affine transform (square root of its 2x2 part's |determinant|)."""
    return np.sqrt(np.abs(np.linalg.det(np.asarray(transforms)[..., :2, :2])))
