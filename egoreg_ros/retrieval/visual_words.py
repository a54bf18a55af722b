"""Image retrieval with visual words and a tf-idf inverted file (Philbin et al., CVPR 2007).

Rank the map's database images by visual-word similarity to a query and keep the top K
(the paper: K = 25). A flat k-means vocabulary (faiss) over the map's own descriptors,
tf-idf weighted bag-of-words vectors (binary tf against burstiness; L2-normalised), scored
by cosine similarity through a sparse inverted file (scipy.sparse CSR: images x words). Feature-agnostic: any float
descriptors (SIFT 128-d, XFeat 64-d).

Why not pycolmap.VisualIndex: in pycolmap 4.2.1 its ``query(options, descriptors, out)``
takes the result list by value; it builds and indexes, but the list stays empty in Python
(checked: 5 indexed images, query returns nothing). So the vocabulary is our own.
The idf is smoothed (log((1+N)/(1+N_w)) + 1) so that small maps keep informative vectors.
The vocabulary is trained on the map's own database descriptors (not a shipped generic
set): the manifest records this.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

log = logging.getLogger(__name__)


def default_num_words(num_descriptors: int) -> int:
    """Vocabulary size: one word per ~30 database descriptors, between 256 and 65536 (larger
    vocabularies retrieve better, Philbin et al.; k-means time grows with the size)."""
    return int(np.clip(num_descriptors // 30, 256, 65536))


@dataclass
class Vocabulary:
    centroids: np.ndarray  # (W, D) float32
    _faiss: object = field(default=None, init=False, repr=False, compare=False)  # search index, built once

    @property
    def num_words(self) -> int:
        return int(self.centroids.shape[0])

    @classmethod
    def train(cls, descriptors: np.ndarray, num_words: int | None = None, seed: int = 0,
              niter: int = 10, max_points_per_word: int = 40) -> "Vocabulary":
        import faiss
        x = np.ascontiguousarray(descriptors, dtype=np.float32)
        if num_words is None:
            num_words = default_num_words(len(x))
        num_words = int(min(num_words, max(1, len(x) // 4)))
        rng = np.random.default_rng(seed)
        if len(x) > num_words * max_points_per_word:
            x = x[rng.choice(len(x), num_words * max_points_per_word, replace=False)]
        km = faiss.Kmeans(x.shape[1], num_words, niter=niter, seed=int(seed), verbose=False,
                          max_points_per_centroid=max_points_per_word, min_points_per_centroid=1,
                          spherical=False)
        km.train(x)
        return cls(np.ascontiguousarray(km.centroids, dtype=np.float32))

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """Nearest visual word of each descriptor."""
        if len(descriptors) == 0:
            return np.zeros(0, np.int64)
        index = self._index()
        _, idx = index.search(np.ascontiguousarray(descriptors, dtype=np.float32), 1)
        return idx[:, 0].astype(np.int64)

    def _index(self):
        if self._faiss is None:
            import faiss
            self._faiss = faiss.IndexFlatL2(self.centroids.shape[1])
            self._faiss.add(self.centroids)
        return self._faiss


class RetrievalIndex:
    """tf-idf inverted file over the database images."""

    def __init__(self, vocabulary: Vocabulary, idf: np.ndarray, db_vectors: sp.csr_matrix):
        self.vocabulary = vocabulary
        self.idf = idf.astype(np.float32)
        self.db_vectors = db_vectors.tocsr().astype(np.float32)  # (n_db, W), rows L2-normalised
        self._inverted = self.db_vectors.T.tocsr()               # (W, n_db): the inverted file

    @classmethod
    def build(cls, vocabulary: Vocabulary, descriptors_per_image: list[np.ndarray]) -> "RetrievalIndex":
        W = vocabulary.num_words
        counts = sp.vstack([_word_counts(vocabulary.assign(d), W) for d in descriptors_per_image]).tocsr()
        n = counts.shape[0]
        df = np.asarray((counts > 0).sum(axis=0)).ravel()
        # smoothed idf: Philbin's log(N / N_w) is zero for a word seen in every image, which
        # on a small map (a handful of images) zeroes most of the vector
        idf = (np.log((1.0 + n) / (1.0 + df)) + 1.0).astype(np.float32)
        idf[df == 0] = 0.0
        return cls(vocabulary, idf, _tfidf(counts, idf))

    def bow(self, descriptors: np.ndarray) -> sp.csr_matrix:
        return _tfidf(_word_counts(self.vocabulary.assign(descriptors), self.vocabulary.num_words), self.idf)

    def scores(self, descriptors: np.ndarray) -> np.ndarray:
        """Cosine similarity of the query's tf-idf vector with every database image."""
        q = self.bow(descriptors)
        return np.asarray((q @ self._inverted).todense()).ravel()

    def query(self, descriptors: np.ndarray, top_k: int = 25) -> tuple[np.ndarray, np.ndarray]:
        """Indices (into the database order) and scores of the top_k images, best first."""
        s = self.scores(descriptors)
        k = min(top_k, len(s))
        if k <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        top = np.argpartition(-s, k - 1)[:k]
        top = top[np.lexsort((top, -s[top]))]  # by score, ties by index (deterministic)
        return top.astype(np.int64), s[top].astype(np.float32)

    # ------------------------------------------------------------ storage
    def to_arrays(self) -> dict[str, np.ndarray]:
        m = self.db_vectors
        return {"centroids": self.vocabulary.centroids, "idf": self.idf, "data": m.data,
                "indices": m.indices, "indptr": m.indptr, "shape": np.asarray(m.shape, np.int64)}

    @classmethod
    def from_arrays(cls, a) -> "RetrievalIndex":
        m = sp.csr_matrix((a["data"], a["indices"], a["indptr"]), shape=tuple(a["shape"]))
        return cls(Vocabulary(np.ascontiguousarray(a["centroids"], np.float32)), a["idf"], m)


def _word_counts(words: np.ndarray, num_words: int) -> sp.csr_matrix:
    """Which words an image has (presence, not counts: a repeated texture's word must not
    dominate the vector: intra-image burstiness, Jegou et al. 2009)."""
    if len(words) == 0:
        return sp.csr_matrix((1, num_words), dtype=np.float32)
    ids = np.unique(words)
    return sp.csr_matrix((np.ones(len(ids), np.float32), (np.zeros_like(ids), ids)), shape=(1, num_words))


def _tfidf(counts: sp.csr_matrix, idf: np.ndarray) -> sp.csr_matrix:
    counts = counts.tocsr().astype(np.float32)
    total = np.asarray(counts.sum(axis=1)).ravel()
    tf = sp.diags(1.0 / np.maximum(total, 1.0)) @ counts
    v = (tf @ sp.diags(idf)).tocsr()
    norm = np.sqrt(np.asarray(v.multiply(v).sum(axis=1)).ravel())
    return (sp.diags(1.0 / np.maximum(norm, 1e-12)) @ v).tocsr().astype(np.float32)
