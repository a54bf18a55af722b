"""The joint Laplacian embedding of a query frame's and a database image's keypoints (Eq. 4-11).

Graph on the p + q keypoints (query first, then database):
- query-to-database weights ``W_qd = P * R`` (Eq. 4): Gaussian affinities of the local
  descriptors, ``P = exp(-||f_i - f_j||^2 / s_f^2)``, times those of the context
  descriptors, ``R = exp(-||c_i - c_j||^2 / s_c^2)`` (``torki``: P alone);
- query-to-query weights ``W_qq = S * G`` (Eq. 7-11) for the spatial variants: spatial
  ``S = exp(-||x_i - x_j||^2 / s_s^2)`` in frame T times, with a window, temporal stability
  ``G = exp(-sum_p (||x_i^{T-p} - x_j^{T-p}|| - ||x_i^T - x_j^T||)^2 / s_g^2)``;
- no database-to-database edges: the paper's objective (Eq. 7, 10) sums only query-db and
  query-query terms.

Embedding: L = D - W, the generalised eigenproblem ``L z = lambda D z`` and the eigenvectors of
the ``dim`` smallest non-trivial eigenvalues (paper: 60), normalised ``Z^T D Z = I`` and
``Z^T D 1 = 0``. It is solved as the equivalent symmetric problem on ``M = D^-1/2 W D^-1/2``
(mu = 1 - lambda, z = D^-1/2 y) with the trivial solution y0 = D^1/2 1 deflated, by ARPACK
(``scipy.sparse.linalg.eigsh``, float32 operator, relative residual tolerance ``EIG_TOL``)
followed by a float64 Rayleigh-Ritz step, or by LAPACK (``scipy.linalg.eigh``) for small
components. The bottom spectrum of these graphs is tightly clustered (the 60th eigenvalue of
M is typically within 1e-3 of 1), so a tight tolerance costs seconds (ARPACK at machine
precision: ~9 s for 2,000 nodes) without changing the matches, which depend on the spanned
subspace, not on individual eigenvectors; docs/BENCHMARKS.md compares the matches of the
default tolerance with the dense LAPACK solution.

Engineering choices (the paper leaves them open; see docs/BENCHMARKS.md):
- Sparse graphs. Each query keypoint keeps its ``k`` best database candidates by the combined
  kernel exponent and each database keypoint its ``k`` best query candidates (union); the
  spatial graph keeps each query keypoint's ``k_spatial`` nearest neighbours in the image
  (union). Affinities outside these k-NN graphs are zero, and so are weights below 1e-8
  (``EDGE_MIN``): a part of the graph tied to the rest only by such weights is numerically a
  separate component and is treated as one.
- Scale-free bandwidths, one rule for every kernel: ``s^2`` is the median over the query
  keypoints of the squared distance to their nearest candidate: for P and R the nearest
  database keypoint in descriptor / context space, for S the nearest other keypoint of the
  frame. For G it is the median of the temporal deviation sums over the spatial edges,
  floored at ``K * (1 px)^2`` (KLT's accuracy) so that a rigidly moving set is not penalised
  for tracking noise. The weights of Eq. 7's two terms are uniform (no relative factor), as
  in the paper.
- Connected components. A graph that falls apart has one zero eigenvalue per component, a
  degenerate bottom spectrum. Each component is embedded on its own (its constant vector is its
  trivial solution) with up to ``dim`` dimensions, those with lambda < 1 (this only bites
  in components smaller than dim, where all modes would otherwise be kept, including the
  oscillating ones that push neighbours apart); distances across components are infinite (the
  null-space indicators separate them), so matches never cross components.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh
from scipy.spatial import cKDTree

log = logging.getLogger(__name__)

DENSE_SOLVER_MAX = 200      # components up to this size are solved densely (LAPACK)
EIG_TOL = 0.1               # ARPACK relative residual tolerance (see module docstring)
EDGE_MIN = 1e-8             # weights below this are numerically no edge (components are structural)
TRACK_NOISE_PX = 1.0        # floor of the temporal bandwidth, per frame (KLT accuracy)


# ------------------------------------------------------------------ affinities
def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(p, q) squared Euclidean distances between rows (float32, clipped at 0)."""
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    d2 = a @ b.T                   # in place from here: one (p, q) array, no temporaries
    d2 *= np.float32(-2.0)
    d2 += np.einsum("ij,ij->i", a, a)[:, None]
    d2 += np.einsum("ij,ij->i", b, b)[None, :]
    return np.maximum(d2, 0.0, out=d2)


def nn_bandwidth(a: np.ndarray, b: np.ndarray, max_rows: int = 256) -> float:
    """s^2 = median over the rows of ``a`` of the squared distance to their nearest row of ``b``.

    Estimated on at most ``max_rows`` evenly spaced rows of ``a`` (deterministic): the median
    of 256 samples is within a few percent of the full one and saves a full distance matrix.
    """
    if len(a) == 0 or len(b) == 0:
        return 1.0
    rows = np.linspace(0, len(a) - 1, min(len(a), max_rows)).round().astype(np.int64)
    s2 = float(np.median(squared_distances(a[rows], b).min(axis=1)))
    return s2 if s2 > 0 else 1.0


def knn_union(cost: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row/col indices (row-major order) of the union of each row's and each column's k
    lowest-cost entries.

    Selected by value: an entry is kept when it is at most its row's or its column's k-th
    smallest cost (``np.partition``, 3x faster than ``argpartition``; the column side on a
    transposed copy, as numpy selects along rows 3-4x faster). Without ties this is exactly
    the union of the k-NN index sets; an entry tied with a k-th smallest is kept too.
    """
    p, q = cost.shape
    kr, kc = min(k, q), min(k, p)
    if kr == 0 or kc == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    kth_r = np.partition(cost, kr - 1, axis=1)[:, kr - 1]
    kth_c = np.partition(np.ascontiguousarray(cost.T), kc - 1, axis=1)[:, kc - 1]
    keep = cost <= kth_r[:, None]
    keep |= cost <= kth_c[None, :]
    r, c = np.nonzero(keep)
    return r.astype(np.int64), c.astype(np.int64)


BANDWIDTH_RULES = ("nn", "median", "local")
LOCAL_SCALING_K = 7         # "local": the kernel of an edge is sigma_i sigma_j, sigma = distance to the 7th candidate


def _kernel_exponent(a: np.ndarray, b: np.ndarray, rule: str, scale: float) -> np.ndarray:
    """(p, q) float32 ``||a_i - b_j||^2 / s^2`` under a bandwidth rule, ``s^2`` times ``scale``:

    - ``nn``: s^2 = median over the rows of ``a`` of the squared distance to the nearest row of
      ``b`` (one global bandwidth, scale-free);
    - ``median``: s^2 = the median of all squared distances (the classic median heuristic);
    - ``local``: self-tuning (Zelnik-Manor & Perona): s^2_ij = sigma_i sigma_j, sigma_i the
      distance of i to its ``LOCAL_SCALING_K``-th nearest row of the other side.
    """
    d2 = squared_distances(a, b)
    if rule == "nn":
        s2 = nn_bandwidth(a, b)
        d2 *= np.float32(1.0 / (s2 * scale))
    elif rule == "median":
        rows = np.linspace(0, len(a) - 1, min(len(a), 256)).round().astype(np.int64)
        s2 = float(np.median(d2[rows]))
        d2 *= np.float32(1.0 / ((s2 if s2 > 0 else 1.0) * scale))
    elif rule == "local":
        kq, kd = min(LOCAL_SCALING_K, d2.shape[1]) - 1, min(LOCAL_SCALING_K, d2.shape[0]) - 1
        sq = np.sqrt(np.partition(d2, kq, axis=1)[:, kq])
        sd = np.sqrt(np.partition(d2, kd, axis=0)[kd, :])
        floor = max(float(np.median(sq)), 1e-12) * 1e-3
        sq, sd = np.maximum(sq, floor), np.maximum(sd, floor)
        d2 /= (np.float32(scale) * sq[:, None] * sd[None, :]).astype(np.float32)
    else:
        raise ValueError(f"unknown bandwidth rule {rule!r} ({', '.join(BANDWIDTH_RULES)})")
    return d2


def cross_affinity(desc_q: np.ndarray, desc_db: np.ndarray, k: int,
                   ctx_q: np.ndarray | None = None, ctx_db: np.ndarray | None = None,
                   scale: float = 1.0, ctx_scale: float = 1.0, rule: str = "nn",
                   edge_min: float = EDGE_MIN, dense_max_nodes: int = 0) -> sp.csr_matrix:
    """Sparse (p, q) query-to-database weights: P (descriptors only) or P * R (with contexts).

    The weight of a candidate is ``exp(-(d_f^2 / s_f^2 + d_c^2 / s_c^2))``, the product of the
    two Gaussian kernels, with the bandwidths of ``rule`` (``_kernel_exponent``) times
    ``scale`` (P) and ``ctx_scale`` (R). Candidates are the k-NN union under that same
    exponent, or every pair (the paper's sum over all pairs) when ``k <= 0`` or the graph has
    at most ``dense_max_nodes`` nodes. Weights at or below ``edge_min`` are no edge.
    """
    p, q = len(desc_q), len(desc_db)
    if p == 0 or q == 0:
        return sp.csr_matrix((p, q), dtype=np.float64)
    if rule == "nn" and ctx_q is not None:
        # one distance product of the bandwidth-scaled, concatenated vectors [f / s_f, c / s_c]
        sf = np.float32(1.0 / np.sqrt(nn_bandwidth(desc_q, desc_db) * scale))
        sc = np.float32(1.0 / np.sqrt(nn_bandwidth(ctx_q, ctx_db) * ctx_scale))
        u = np.hstack([np.asarray(desc_q, np.float32) * sf, np.asarray(ctx_q, np.float32) * sc])
        v = np.hstack([np.asarray(desc_db, np.float32) * sf, np.asarray(ctx_db, np.float32) * sc])
        expo = squared_distances(u, v)
    else:
        expo = _kernel_exponent(desc_q, desc_db, rule, scale)
        if ctx_q is not None:
            expo += _kernel_exponent(ctx_q, ctx_db, rule, ctx_scale)
    if k <= 0 or (dense_max_nodes and p + q <= dense_max_nodes):
        # dense: every pair whose weight survives the cut (exp(-x) > edge_min <=> x < -log edge_min)
        cut = -np.log(edge_min) if edge_min > 0 else np.inf
        r, c = np.nonzero(expo < cut)
    else:
        r, c = knn_union(expo, k)
    w = np.exp(-expo[r, c].astype(np.float64))
    keep = w > edge_min
    return sp.csr_matrix((w[keep], (r[keep], c[keep])), shape=(p, q))


def spatial_edges(xy: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Undirected k-NN edges (i < j) of image positions and the spatial bandwidth s_s^2
    (median over keypoints of the squared distance to the nearest other keypoint)."""
    n = len(xy)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 1.0
    kk = min(k, n - 1)
    dist, nb = cKDTree(xy).query(xy, k=kk + 1)
    i = np.repeat(np.arange(n), kk)
    j = nb[:, 1:].ravel()
    a, b = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(a.astype(np.int64) * n + b)
    s2 = float(np.median(dist[:, 1] ** 2))
    return key // n, key % n, s2 if s2 > 0 else 1.0


def spatial_weights(xy: np.ndarray, i: np.ndarray, j: np.ndarray, s2: float) -> np.ndarray:
    """S_ij = exp(-||x_i - x_j||^2 / s_s^2)."""
    d2 = np.sum((xy[i] - xy[j]) ** 2, axis=1).astype(np.float64)
    return np.exp(-d2 / s2)


def temporal_weights(positions: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """G_ij (Eq. 11) from track positions (K+1, n, 2), positions[0] = frame T.

    The deviation of every previous frame's pairwise distance from frame T's, squared and summed
    over the K frames; s_g^2 = max(median over the edges, K * TRACK_NOISE_PX^2).

    Tracks may be partial (NaN from the frame where a keypoint was lost, when the matcher keeps
    keypoints that do not track through the whole window): an edge whose two ends are both
    tracked through n < K frames gets its sum over those frames times K / n; an edge with an
    end tracked through no frame gets the weight of the median edge (nothing is known of its
    stability). The bandwidth is set on the edges tracked through all K frames (all edges
    when there are fewer than 8 of those).
    """
    positions = np.asarray(positions, np.float64)
    K = positions.shape[0] - 1
    if K < 1 or i.size == 0:
        return np.ones(i.shape, np.float64)
    dist = np.linalg.norm(positions[:, i] - positions[:, j], axis=2)     # (K+1, e), NaN where lost
    dev2 = (dist[1:] - dist[0][None]) ** 2
    seen = np.isfinite(dev2)
    n = seen.sum(axis=0)
    dev = np.where(seen, dev2, 0.0).sum(axis=0)
    full = n == K
    partial = (n > 0) & ~full
    dev[partial] *= K / n[partial]
    ref = dev[full] if np.count_nonzero(full) >= 8 else dev[n > 0]
    med = float(np.median(ref)) if ref.size else 0.0
    s2 = max(med, K * TRACK_NOISE_PX ** 2)
    dev[n == 0] = med
    return np.exp(-dev / s2)


def within_query_affinity(xy: np.ndarray, k: int, track_positions: np.ndarray | None = None,
                          weight: float = 1.0, scale: float = 1.0,
                          edge_min: float = EDGE_MIN) -> sp.csr_matrix:
    """Sparse symmetric (p, p) ``weight * S`` (or ``weight * S * G`` with track positions
    (K+1, p, 2)); the spatial bandwidth s_s^2 is ``scale`` times the rule's."""
    xy = np.asarray(xy, np.float64)
    n = len(xy)
    i, j, s2 = spatial_edges(xy, k)
    w = spatial_weights(xy, i, j, s2 * scale)
    if track_positions is not None:
        w = w * temporal_weights(track_positions, i, j)
    w = w * weight
    keep = w > edge_min
    W = sp.coo_matrix((w[keep], (i[keep], j[keep])), shape=(n, n))
    return (W + W.T).tocsr()


# ------------------------------------------------------------------ the eigenproblem
@dataclass
class Embedding:
    """Embedded coordinates of the query and database keypoints.

    zq, zd:       (p, dim), (q, dim) coordinates (rows of nodes not in the graph are NaN)
    comp_q/_d:    connected component of each node (-1: isolated, not embedded)
    eigenvalues:  per component, the generalised eigenvalues kept (lambda of L z = lambda D z)
    """
    zq: np.ndarray
    zd: np.ndarray
    comp_q: np.ndarray
    comp_d: np.ndarray
    eigenvalues: list


def _solve_component(W: sp.csr_matrix, dim: int, tol: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Bottom ``dim`` non-trivial generalised eigenpairs (lambda, z) of (D - W, D), one component.

    Symmetric form: M = D^-1/2 W D^-1/2, mu = 1 - lambda, z = D^-1/2 y. The trivial solution
    (y0 = D^1/2 1 / |.|, mu = 1) is deflated explicitly, M' = M - y0 y0^T, so every returned z
    satisfies z^T D 1 = 0 and Z^T D Z = I to rounding. ``tol`` is ARPACK's relative residual
    tolerance (|M' y - mu y| <= tol |mu|; the operator is float32 for tol >= 1e-4); tol <= 0 or a
    component of at most DENSE_SOLVER_MAX nodes is solved exactly by LAPACK.
    """
    n = W.shape[0]
    deg = np.asarray(W.sum(axis=1)).ravel()
    dinv = 1.0 / np.sqrt(deg)
    M = sp.csr_matrix(W, copy=True)
    M.data *= dinv[np.repeat(np.arange(n), np.diff(M.indptr))] * dinv[M.indices]
    y0 = np.sqrt(deg) / np.linalg.norm(np.sqrt(deg))
    k = min(dim, n - 1)
    if n <= DENSE_SOLVER_MAX or tol <= 0:
        Md = M.toarray() - np.outer(y0, y0)
        mu, y = scipy.linalg.eigh(Md, subset_by_index=[n - k, n - 1])
    else:
        dt = np.float32 if tol >= 1e-4 else np.float64
        Mt, y0t = M.astype(dt), y0.astype(dt)
        op = LinearOperator((n, n), matvec=lambda x: Mt @ x - y0t * (y0t @ x), dtype=dt)
        v0 = np.random.default_rng(seed).standard_normal(n).astype(dt)
        ncv = min(n - 1, k + 20)
        try:
            mu, y = eigsh(op, k=k, which="LA", v0=v0, tol=tol, ncv=ncv, maxiter=50 * n)
        except ArpackNoConvergence as exc:
            log.warning("ARPACK: %d of %d eigenvectors converged; using those", len(exc.eigenvalues), k)
            mu, y = exc.eigenvalues, exc.eigenvectors
        # re-orthonormalise (Cholesky QR) and Rayleigh-Ritz in float64 (float32 Ritz vectors are
        # orthonormal to ~1e-6 only): the constraints then hold to rounding
        y = y.astype(np.float64)
        y -= np.outer(y0, y0 @ y)
        y = scipy.linalg.solve_triangular(np.linalg.cholesky(y.T @ y), y.T, lower=True).T
        T = y.T @ (M @ y)
        mu, U = np.linalg.eigh((T + T.T) / 2)
        y = y @ U
    order = np.argsort(-mu)
    mu, y = mu[order], y[:, order]
    if k == n - 1:
        # a component no larger than dim + 1 keeps all its modes: drop the oscillating ones
        # (lambda >= 1), which push neighbours apart
        keep = mu > 0.0
        mu, y = mu[keep], y[:, keep]
    return 1.0 - mu, y * dinv[:, None]


def joint_graph(W_qd: sp.spmatrix, W_qq: sp.spmatrix | None = None) -> sp.csr_matrix:
    """The (p + q)-node weight matrix [[W_qq, W_qd], [W_qd^T, 0]] (query nodes first), float64."""
    W_qd = sp.csr_matrix(W_qd, dtype=np.float64)
    p, q = W_qd.shape
    W_qq = sp.csr_matrix((p, p)) if W_qq is None else sp.csr_matrix(W_qq, dtype=np.float64)
    return sp.bmat([[W_qq, W_qd], [W_qd.T, sp.csr_matrix((q, q))]], format="csr")


def joint_embedding(W_qd: sp.spmatrix, W_qq: sp.spmatrix | None = None, dim: int = 60,
                    tol: float = EIG_TOL, seed: int = 0) -> Embedding:
    """Solve L z = lambda D z on the graph [[W_qq, W_qd], [W_qd^T, 0]] (see module docstring)."""
    p, q = W_qd.shape
    W = joint_graph(W_qd, W_qq)
    deg = np.asarray(W.sum(axis=1)).ravel()
    live = np.flatnonzero(deg > 0)
    comp = np.full(p + q, -1, np.int64)
    Z = np.full((p + q, dim), np.nan)
    eigenvalues = []
    if live.size:
        Wl = W if live.size == p + q else W[live][:, live]
        ncomp, labels = connected_components(Wl, directed=False)
        sizes = np.bincount(labels, minlength=ncomp)
        for c in np.argsort(-sizes):
            nodes = np.flatnonzero(labels == c)
            if len(nodes) < 2:
                continue
            lam, z = _solve_component(Wl if ncomp == 1 else Wl[nodes][:, nodes], dim, tol, seed)
            idx = live[nodes]
            comp[idx] = c
            Z[idx] = 0.0
            Z[idx, :z.shape[1]] = z
            eigenvalues.append(lam)
    return Embedding(Z[:p], Z[p:], comp[:p], comp[p:], eigenvalues)


def _principal_cosine(a: np.ndarray, b: np.ndarray, deg: np.ndarray) -> float:
    """Mean cosine of the principal angles between span(a) and span(b) in the D inner product."""
    w = np.sqrt(deg)[:, None]
    qa, _ = np.linalg.qr(a * w)
    qb, _ = np.linalg.qr(b * w)
    return float(np.linalg.svd(qa.T @ qb, compute_uv=False).mean())


def subspace_agreement(W_qd: sp.spmatrix, W_qq: sp.spmatrix | None = None, dim: int = 60,
                       tol: float = EIG_TOL, seed: int = 0) -> dict:
    """How well the embedding at ``tol`` spans the exact one, on the graph's largest component:
    the mean principal cosine of its subspace to the exact (LAPACK) subspace and to the subspace
    of another start vector (seed + 1), and the largest eigenvalue kept by each (``egoreg bench
    speed --subspace``; docs/BENCHMARKS.md, seed replicates)."""
    W = joint_graph(W_qd, W_qq)
    _, labels = connected_components(W, directed=False)
    nodes = np.flatnonzero(labels == np.argmax(np.bincount(labels)))
    Wc = W[nodes][:, nodes]
    deg = np.asarray(Wc.sum(axis=1)).ravel()
    lam_x, z_x = _solve_component(Wc, dim, 0.0)
    lam, z = _solve_component(Wc, dim, tol, seed)
    _, z2 = _solve_component(Wc, dim, tol, seed + 1)
    return {"nodes": int(len(nodes)), "cos_exact": _principal_cosine(z, z_x, deg),
            "cos_other_seed": _principal_cosine(z, z2, deg),
            "lambda_max": float(lam.max()), "lambda_max_exact": float(lam_x.max())}

