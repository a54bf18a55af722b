"""A two-level visual vocabulary for large maps (a vocabulary tree, Nister & Stewenius 2006).

The flat vocabulary of ``retrieval.Vocabulary`` assigns a descriptor by comparing it with every
word: with one word per 30 database descriptors, a 1,000-photo map has 65,536 words, and
training (k-means over millions of descriptors) and assigning a query's 4,000 descriptors
(34 GFLOP) both grow with the map. Here C coarse words (k-means on a sample) each own a block
of fine words (k-means on the sample points of that cell, as many as the cell's share of
the total): a descriptor goes to its nearest coarse word, then to the nearest fine word of
that block, about 2 sqrt(W) comparisons instead of W. Used when the flat vocabulary would
have more than ``TREE_MIN_WORDS`` words; smaller maps keep the flat one (unchanged).

Deterministic for a seed (faiss k-means with that seed; one thread count). Stored in the
retrieval file beside the flat layout's ``centroids`` (the fine words, in block order):
``coarse_centroids`` (C, D) and ``coarse_offsets`` (C + 1,).
"""
from __future__ import annotations

import numpy as np

from .visual_words import RetrievalIndex, default_num_words

TREE_MIN_WORDS = 8192


class TreeVocabulary:
    def __init__(self, centroids: np.ndarray, coarse: np.ndarray, offsets: np.ndarray):
        self.centroids = np.ascontiguousarray(centroids, np.float32)
        self.coarse = np.ascontiguousarray(coarse, np.float32)
        self.offsets = np.asarray(offsets, np.int64)
        self._norms = np.einsum("ij,ij->i", self.centroids, self.centroids)
        self._coarse_index = None

    @property
    def num_words(self) -> int:
        return int(self.centroids.shape[0])

    @classmethod
    def train(cls, descriptors: np.ndarray, num_words: int | None = None, seed: int = 0,
              niter: int = 10, points_per_word: int = 12) -> "TreeVocabulary":
        import faiss
        x = np.ascontiguousarray(descriptors, np.float32)
        W = int(num_words or default_num_words(len(x)))
        W = min(W, max(1, len(x) // 4))
        rng = np.random.default_rng(seed)
        if len(x) > W * points_per_word:
            x = x[np.sort(rng.choice(len(x), W * points_per_word, replace=False))]
        C = int(min(max(16, round(np.sqrt(W))), max(1, len(x) // 40)))
        km = faiss.Kmeans(x.shape[1], C, niter=niter, seed=int(seed), verbose=False,
                          max_points_per_centroid=256, min_points_per_centroid=1)
        km.train(x)
        coarse = np.ascontiguousarray(km.centroids, np.float32)
        _, a = km.index.search(x, 1)
        a = a[:, 0]
        counts = np.bincount(a, minlength=C)
        share = np.maximum(1, np.round(W * counts / max(1, counts.sum()))).astype(int)
        share = np.minimum(share, np.maximum(1, counts // 2))
        blocks, offsets = [], [0]
        for c in range(C):
            pts = x[a == c]
            k = int(share[c]) if len(pts) else 0
            if k == 0:
                blocks.append(coarse[c:c + 1])
            elif k == 1:
                blocks.append(pts.mean(0, keepdims=True).astype(np.float32))
            else:
                sub = faiss.Kmeans(x.shape[1], k, niter=niter, seed=int(seed) + c + 1, verbose=False,
                                   max_points_per_centroid=256, min_points_per_centroid=1)
                sub.train(np.ascontiguousarray(pts))
                blocks.append(np.ascontiguousarray(sub.centroids, np.float32))
            offsets.append(offsets[-1] + len(blocks[-1]))
        return cls(np.concatenate(blocks), coarse, np.asarray(offsets, np.int64))

    def _coarse(self):
        if self._coarse_index is None:
            import faiss
            self._coarse_index = faiss.IndexFlatL2(self.coarse.shape[1])
            self._coarse_index.add(self.coarse)
        return self._coarse_index

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """Word of each descriptor: nearest coarse word, then nearest fine word of its block."""
        if len(descriptors) == 0:
            return np.zeros(0, np.int64)
        x = np.ascontiguousarray(descriptors, np.float32)
        _, c = self._coarse().search(x, 1)
        c = c[:, 0]
        out = np.empty(len(x), np.int64)
        order = np.argsort(c, kind="stable")
        bounds = np.searchsorted(c[order], np.arange(len(self.coarse) + 1))
        for k in np.flatnonzero(np.diff(bounds)):
            idx = order[bounds[k]:bounds[k + 1]]
            s, e = self.offsets[k], self.offsets[k + 1]
            d = self._norms[None, s:e] - 2.0 * (x[idx] @ self.centroids[s:e].T)
            out[idx] = s + np.argmin(d, axis=1)
        return out

    def to_arrays(self) -> dict:
        return {"coarse_centroids": self.coarse, "coarse_offsets": self.offsets}


def train_vocabulary(descriptors: np.ndarray, seed: int = 0):
    """The flat vocabulary for small maps (as before), the tree above TREE_MIN_WORDS words."""
    from .visual_words import Vocabulary
    if default_num_words(len(descriptors)) <= TREE_MIN_WORDS:
        return Vocabulary.train(descriptors, seed=seed)
    return TreeVocabulary.train(descriptors, seed=seed)


def index_to_arrays(index: RetrievalIndex) -> dict:
    a = index.to_arrays()
    if isinstance(index.vocabulary, TreeVocabulary):
        a.update(index.vocabulary.to_arrays())
    return a


def index_from_arrays(a) -> RetrievalIndex:
    if "coarse_centroids" not in a:
        return RetrievalIndex.from_arrays(a)
    import scipy.sparse as sp
    m = sp.csr_matrix((a["data"], a["indices"], a["indptr"]), shape=tuple(a["shape"]))
    return RetrievalIndex(TreeVocabulary(a["centroids"], a["coarse_centroids"], a["coarse_offsets"]), a["idf"], m)
