"""A DBoW2 vocabulary of binary words and its inverted-index database.

Galvez-Lopez and Tardos, "Bags of binary words for fast place recognition in image sequences",
IEEE T-RO 28(5), 2012 (sec. III-IV), as ORB-SLAM uses it (Mur-Artal, Montiel and Tardos,
"ORB-SLAM: a versatile and accurate monocular SLAM system", IEEE T-RO 31(5), 2015):

* the vocabulary is a tree built by hierarchical k-medians on binary descriptors: ``k`` children
  per node, ``L`` levels, k-means++ seeding, Hamming distance, each centroid the bitwise majority
  of its cluster; the leaves are the words;
* each word is weighted by its inverse document frequency over the training images,
  ``idf_i = log(N / n_i)``; an image's bag of words is the tf-idf vector, L1-normalized;
* two vectors are compared by the L1 score ``s(v, w) = 1 - 0.5 * |v/|v| - w/|w||_1`` (eq. 2), in
  [0, 1], 1 for identical bags;
* the database keeps an inverted index (word -> images holding it, with the weight), so a query
  touches only the images that share a word with it;
* the direct index groups an image's features by their ancestor node at a chosen level, so that
  matching between two images compares only features under the same node (sec. IV-B).

Pure numpy: no file I/O, no OpenCV.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances between packed binary descriptors.

    Parameters
    ----------
    a : ndarray, shape (n, B), uint8
    b : ndarray, shape (m, B), uint8

    Returns
    -------
    ndarray, shape (n, m), int32
        Number of differing bits.
    """
    x = np.bitwise_xor(a[:, None, :], b[None, :, :])
    if hasattr(np, "bitwise_count"):  # numpy >= 2.0: a hardware popcount
        return np.bitwise_count(x).sum(axis=-1, dtype=np.int32)
    return _POPCOUNT[x].sum(axis=-1, dtype=np.int32)


def majority_bits(descriptors: np.ndarray) -> np.ndarray:
    """The binary centroid of a cluster: each bit set when at least half the members set it.

    DBoW2's ``FORB::meanValue`` rule (a bit is 1 when its count is >= ceil(n / 2)); under the
    Hamming distance it minimizes the sum of distances to the members bit by bit (a k-medians
    step).
    """
    bits = np.unpackbits(descriptors, axis=1)
    n = len(descriptors)
    return np.packbits(bits.sum(axis=0) >= (n + 1) // 2)


def _kmeans_pp_seeds(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding (Arthur and Vassilvitskii, SODA 2007) with Hamming distances: each
    next seed drawn with probability proportional to the squared distance to the nearest seed,
    as DBoW2's ``initiateClustersKMpp``."""
    seeds = [int(rng.integers(len(x)))]
    nearest = hamming(x, x[seeds[0] : seeds[0] + 1])[:, 0].astype(np.float64)
    while len(seeds) < k:
        w = nearest**2
        total = w.sum()
        if total == 0:  # fewer distinct descriptors than k: stop with the distinct ones
            break
        s = int(rng.choice(len(x), p=w / total))
        seeds.append(s)
        nearest = np.minimum(nearest, hamming(x, x[s : s + 1])[:, 0])
    return x[seeds]


def kmedians(
    x: np.ndarray, k: int, rng: np.random.Generator, max_iter: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Binary k-medians: k-means++ seeds, then alternate nearest-centroid assignment and
    majority-bit centroids until the assignment stops changing (DBoW2's ``HKmeansStep``).

    Returns
    -------
    centroids : ndarray, shape (c, B), uint8
        ``c <= k`` non-empty clusters.
    labels : ndarray, shape (n,), int
        Cluster of each row of ``x``.
    """
    if len(x) <= k:  # DBoW2: as many clusters as descriptors, each its own centroid
        return x.copy(), np.arange(len(x))
    centroids = _kmeans_pp_seeds(x, k, rng)
    labels = np.full(len(x), -1)
    for _ in range(max_iter):
        new = np.argmin(hamming(x, centroids), axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        keep = np.unique(labels)  # drop clusters that lost all their members
        centroids = np.stack([majority_bits(x[labels == c]) for c in keep])
        labels = np.searchsorted(keep, labels)
    labels = np.argmin(hamming(x, centroids), axis=1)
    keep = np.unique(labels)
    return centroids[keep], np.searchsorted(keep, labels)


@dataclass
class BowVector:
    """A sparse bag of words: sorted word ids and their tf-idf weights (L1 norm 1, or empty)."""

    words: np.ndarray
    weights: np.ndarray


def l1_score(v: BowVector, w: BowVector) -> float:
    """DBoW2's L1 score ``1 - 0.5 * |v - w|_1`` of two L1-normalized bags (eq. 2).

    For non-negative unit-L1 vectors ``|v - w|_1 = 2 - 2 * sum_i min(v_i, w_i)``, so the score is
    the sum of the minima over the shared words.  An empty bag (an image without features)
    scores 0 against everything.
    """
    common, iv, iw = np.intersect1d(v.words, w.words, assume_unique=True, return_indices=True)
    return float(np.minimum(v.weights[iv], w.weights[iw]).sum()) if len(common) else 0.0


class Vocabulary:
    """A vocabulary tree of binary words (DBoW2).

    Attributes
    ----------
    centroids : ndarray, shape (nodes, B), uint8
        Each node's binary centroid (the root's is unused).
    children : ndarray, shape (nodes, k), int
        Child node ids, ``-1`` padded.
    depth : ndarray, shape (nodes,), int
        Level of each node, the root at 0.
    word_of_node : ndarray, shape (nodes,), int
        Word id of each leaf, ``-1`` for inner nodes.
    idf : ndarray, shape (words,)
        Inverse document frequency ``log(N / n_i)`` of each word over the N training images.
    """

    def __init__(
        self, centroids: np.ndarray, children: np.ndarray, depth: np.ndarray, idf: np.ndarray | None = None
    ) -> None:
        self.centroids = centroids
        self.children = children
        self.depth = depth
        leaves = np.flatnonzero((children < 0).all(axis=1))
        leaves = leaves[leaves != 0] if len(children) > 1 else leaves
        self.word_of_node = np.full(len(children), -1)
        self.word_of_node[leaves] = np.arange(len(leaves))
        self.idf = np.ones(len(leaves)) if idf is None else np.asarray(idf, dtype=np.float64)
        if len(self.idf) != len(leaves):
            raise ValueError(f"{len(self.idf)} idf weights for {len(leaves)} words")

    @property
    def size(self) -> int:
        """Number of words (leaves)."""
        return len(self.idf)

    @property
    def branching(self) -> int:
        return self.children.shape[1]

    @property
    def levels(self) -> int:
        return int(self.depth.max())

    @classmethod
    def train(
        cls,
        descriptor_sets: Sequence[np.ndarray],
        branching: int = 10,
        levels: int = 5,
        seed: int = 0,
        max_iter: int = 50,
    ) -> Vocabulary:
        """Build the tree by hierarchical k-medians and weight the words by idf.

        Parameters
        ----------
        descriptor_sets : sequence of ndarray, shape (n_i, B), uint8
            The binary descriptors of each training image (an image is one document for idf).
        branching : int
            ``k``, children per node; DBoW2 and ORB-SLAM use 10.
        levels : int
            ``L``, depth of the tree: at most ``k**L`` words.  ORB-SLAM's vocabulary has L = 6
            (10^6 words) from a large image set; with a few tens of thousands of training
            descriptors L = 5 already leaves most leaves with one or two descriptors.
        seed : int
            Seed of the k-means++ draws: the same descriptors and seed give the same tree.
        max_iter : int
            Cap on k-medians iterations per node (DBoW2 iterates to convergence; the cap only
            bounds rare oscillations).
        """
        sets = [np.ascontiguousarray(d, dtype=np.uint8) for d in descriptor_sets if len(d)]
        if not sets:
            raise ValueError("no training descriptors")
        x = np.vstack(sets)
        rng = np.random.default_rng(seed)
        centroids = [np.zeros(x.shape[1], dtype=np.uint8)]
        depth = [0]
        children: list[list[int]] = [[]]
        leaf_of_row = np.zeros(len(x), dtype=np.int64)
        # Breadth-first, so that node ids (and the rng's draws) follow a fixed order.
        queue = [(0, np.arange(len(x)))]
        while queue:
            node, rows = queue.pop(0)
            leaf_of_row[rows] = node
            if depth[node] >= levels or len(rows) <= 1:
                continue
            cents, labels = kmedians(x[rows], branching, rng, max_iter)
            if len(cents) <= 1 and depth[node] > 0:  # identical descriptors: nothing to split
                continue
            for c in range(len(cents)):
                child = len(centroids)
                centroids.append(cents[c])
                depth.append(depth[node] + 1)
                children.append([])
                children[node].append(child)
                queue.append((child, rows[labels == c]))
        child_arr = np.full((len(children), branching), -1)
        for n, ch in enumerate(children):
            child_arr[n, : len(ch)] = ch
        vocab = cls(np.stack(centroids), child_arr, np.array(depth))
        # idf as DBoW2's setNodeWeights: each training image's features quantized by the tree
        # (not by their clustering labels), n_i the images holding word i.
        holding = np.zeros(vocab.size)
        for d in sets:
            holding[np.unique(vocab.quantize(d)[0])] += 1
        vocab.idf = np.log(len(sets) / np.maximum(holding, 1))
        return vocab

    def quantize(self, descriptors: np.ndarray, direct_level: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Descend the tree with each descriptor to its word (DBoW2's ``transform``).

        At each level the child with the nearest centroid (Hamming) is taken, as DBoW2 does.

        Parameters
        ----------
        descriptors : ndarray, shape (n, B), uint8
        direct_level : int
            Level of the direct-index nodes, counted from the root (ORB-SLAM: ``levelsup = 4``
            on its 6-level tree, i.e. level 2, about 100 nodes).

        Returns
        -------
        words : ndarray, shape (n,), int
            Word id of each descriptor.
        nodes : ndarray, shape (n,), int
            Its ancestor at ``direct_level`` (its leaf when the leaf is shallower).
        """
        d = np.ascontiguousarray(descriptors, dtype=np.uint8)
        node = np.zeros(len(d), dtype=np.int64)
        direct = None
        for level in range(1, self.levels + 1):
            if level - 1 == direct_level:  # every descriptor is now at depth direct_level or a leaf
                direct = node.copy()
            ch = self.children[node]
            rows = np.flatnonzero((ch >= 0).any(axis=1))  # descriptors not yet at a leaf
            if not len(rows):
                break
            cand = ch[rows]
            x = np.bitwise_xor(self.centroids[np.maximum(cand, 0)], d[rows, None, :])
            dist = (np.bitwise_count(x) if hasattr(np, "bitwise_count") else _POPCOUNT[x]).sum(
                axis=-1, dtype=np.int32
            )
            dist[cand < 0] = np.iinfo(np.int32).max
            node[rows] = cand[np.arange(len(rows)), np.argmin(dist, axis=1)]
        if direct is None:
            direct = node.copy()  # the descent ended above direct_level: the leaves stand in
        return self.word_of_node[node], direct

    def bow(self, words: np.ndarray) -> BowVector:
        """tf-idf bag of words of one image's words, L1-normalized (DBoW2's TF_IDF, L1_NORM).

        Each occurrence adds the word's idf, so a word's weight is ``(n_id / n_d) * idf_i`` after
        normalization.
        """
        ids, counts = np.unique(np.asarray(words, dtype=np.int64), return_counts=True)
        w = counts * self.idf[ids]
        keep = w > 0  # words in every training image carry no information (idf 0)
        ids, w = ids[keep], w[keep]
        total = w.sum()
        return BowVector(ids, w / total if total > 0 else w)


class BowDatabase:
    """Bags of words of stored images with an inverted index (DBoW2's ``TemplatedDatabase``).

    ``query`` scores a bag against every stored one by the L1 score, visiting only the inverted
    lists of the query's words; the result equals :meth:`brute_force`.
    """

    def __init__(self) -> None:
        self.vectors: list[BowVector] = []
        self._index: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.vectors)

    def add(self, v: BowVector) -> int:
        """Store a bag; returns its entry id."""
        self.vectors.append(v)
        self._index = None
        return len(self.vectors) - 1

    def _inverted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._index is None:
            words = np.concatenate([v.words for v in self.vectors] + [np.zeros(0, np.int64)])
            weights = np.concatenate([v.weights for v in self.vectors] + [np.zeros(0)])
            entries = np.repeat(np.arange(len(self.vectors)), [len(v.words) for v in self.vectors])
            order = np.argsort(words, kind="stable")
            self._index = (words[order], entries[order], weights[order])
        return self._index

    def query(self, v: BowVector) -> np.ndarray:
        """L1 scores of ``v`` against every stored bag, shape (len(self),)."""
        words, entries, weights = self._inverted()
        lo = np.searchsorted(words, v.words, side="left")
        hi = np.searchsorted(words, v.words, side="right")
        n = hi - lo
        if not n.sum():
            return np.zeros(len(self))
        # Positions lo[i] .. hi[i]-1 of every inverted list, flattened.
        pos = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(n.sum())
        mins = np.minimum(np.repeat(v.weights, n), weights[pos])
        return np.bincount(entries[pos], weights=mins, minlength=len(self))

    def brute_force(self, v: BowVector) -> np.ndarray:
        """The same scores by the definition ``1 - 0.5 |v - w|_1`` on dense vectors (for tests)."""
        size = max([int(x.words.max()) + 1 for x in [*self.vectors, v] if len(x.words)] + [1])
        dense_v = np.zeros(size)
        dense_v[v.words] = v.weights
        out = np.zeros(len(self))
        for i, w in enumerate(self.vectors):
            if not len(w.words) or not len(v.words):
                continue  # an empty bag scores 0, as in l1_score
            dense_w = np.zeros(size)
            dense_w[w.words] = w.weights
            out[i] = 1.0 - 0.5 * np.abs(dense_v - dense_w).sum()
        return out
