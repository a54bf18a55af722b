"""The joint Laplacian embedding: affinities, spatial/temporal terms, the eigenproblem."""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from egoreg_ros.matchers.embedding import laplacian as emb


def _blocks(W_qd, W_qq=None):
    p, q = W_qd.shape
    W_qq = sp.csr_matrix((p, p)) if W_qq is None else W_qq
    return sp.bmat([[W_qq, W_qd], [W_qd.T, sp.csr_matrix((q, q))]]).toarray()


def _random_bipartite(rng, p, q, k):
    """Query/database descriptors in 3-d (so that the k-NN graph is connected), the first
    min(p, q) database rows noisy copies of the query rows."""
    a = rng.standard_normal((p, 3))
    b = np.vstack([a[:min(p, q)] + 0.5 * rng.standard_normal((min(p, q), 3)),
                   rng.standard_normal((max(0, q - p), 3))])
    W = emb.cross_affinity(a.astype(np.float32), b.astype(np.float32), k)
    from scipy.sparse.csgraph import connected_components
    assert connected_components(_blocks(W))[0] == 1
    return W


def test_knn_union_against_brute_force():
    rng = np.random.default_rng(0)
    C = rng.random((30, 20))
    r, c = emb.knn_union(C, 3)
    got = set(zip(r.tolist(), c.tolist()))
    want = {(i, j) for i in range(30) for j in np.argsort(C[i])[:3]}
    want |= {(i, j) for j in range(20) for i in np.argsort(C[:, j])[:3]}
    assert got == want


def test_cross_affinity_is_product_of_gaussian_kernels():
    rng = np.random.default_rng(1)
    fq, fd = rng.standard_normal((40, 16)).astype(np.float32), rng.standard_normal((30, 16)).astype(np.float32)
    cq, cd = rng.standard_normal((40, 10)).astype(np.float32), rng.standard_normal((30, 10)).astype(np.float32)
    W = emb.cross_affinity(fq, fd, 4, cq, cd).tocoo()
    df = ((fq[:, None] - fd[None]) ** 2).sum(-1)
    dc = ((cq[:, None] - cd[None]) ** 2).sum(-1)
    sf, sc = np.median(df.min(1)), np.median(dc.min(1))           # 40 rows < 256: exact median
    P, R = np.exp(-df / sf), np.exp(-dc / sc)
    np.testing.assert_allclose(W.data, (P * R)[W.row, W.col], rtol=1e-4)
    # torki: P alone
    Wp = emb.cross_affinity(fq, fd, 4).tocoo()
    np.testing.assert_allclose(Wp.data, P[Wp.row, Wp.col], rtol=1e-4)


def test_spatial_weights_and_bandwidth():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [10.0, 10.0]])
    S = emb.within_query_affinity(xy, 2).toarray()
    np.testing.assert_allclose(S, S.T)
    # s^2 = median of nearest-neighbour squared distances: [1, 1, 4, 100-ish] -> 2.5
    d1 = np.array([1.0, 1.0, 4.0, ((xy[3] - xy[2]) ** 2).sum()])
    s2 = np.median(d1)
    assert np.isclose(S[0, 1], np.exp(-1.0 / s2)) and np.isclose(S[0, 2], np.exp(-4.0 / s2))


def test_temporal_term_rewards_rigid_motion_and_penalises_inconsistent_points():
    rng = np.random.default_rng(2)
    n, K = 60, 5
    xy = rng.uniform(0, 300, (n, 2))
    pos = np.empty((K + 1, n, 2))
    for p in range(K + 1):                                   # rigid: rotation + translation
        th = 0.02 * p
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        pos[p] = xy @ R.T + [4.0 * p, -2.0 * p]
    pos += rng.normal(0, 0.2, pos.shape)                      # KLT-level noise
    pos[1:, 0] += rng.normal(0, 15.0, (K, 2))                 # keypoint 0 moves on its own
    i, j, _ = emb.spatial_edges(xy, 8)
    G = emb.temporal_weights(pos, i, j)
    touches0 = (i == 0) | (j == 0)
    assert touches0.any()
    assert np.median(G[~touches0]) > 0.8                      # rigid edges barely penalised
    assert np.quantile(G[~touches0], 0.05) > 0.4
    assert G[touches0].max() < 0.05                           # the inconsistent one cut off
    # in the joint graph the inconsistent keypoint loses its spatial support
    W = emb.within_query_affinity(xy, 8, pos).toarray()
    S = emb.within_query_affinity(xy, 8).toarray()
    assert W[0].sum() < 0.05 * S[0].sum()
    assert np.median(W[1:].sum(1) / S[1:].sum(1)) > 0.8


def test_generalised_eigenproblem_constraints_and_residual():
    rng = np.random.default_rng(4)
    W_qd = _random_bipartite(rng, 150, 120, 5)
    W_qq = emb.within_query_affinity(rng.uniform(0, 100, (150, 2)), 6)
    for Wqq in (None, W_qq):
        e = emb.joint_embedding(W_qd, Wqq, dim=20, tol=1e-12)
        W = _blocks(W_qd, Wqq)
        Z = np.vstack([e.zq, e.zd])
        assert np.isfinite(Z).all() and len(e.eigenvalues) == 1
        d = W.sum(1)
        D, L = np.diag(d), np.diag(d) - W
        np.testing.assert_allclose(Z.T @ D @ Z, np.eye(Z.shape[1]), atol=1e-9)   # Z^T D Z = I
        np.testing.assert_allclose(Z.T @ d, 0.0, atol=1e-9)                      # Z^T D 1 = 0
        lam = e.eigenvalues[0]
        np.testing.assert_allclose(L @ Z, D @ Z * lam, atol=1e-9)                 # L z = lambda D z
        # the bottom non-trivial spectrum, from an independent dense solver
        ref = scipy.linalg.eigh(L, D, eigvals_only=True)[1:21]
        np.testing.assert_allclose(np.sort(lam), ref, atol=1e-9)
        # tol <= 0: the exact LAPACK path gives the same spectrum
        e0 = emb.joint_embedding(W_qd, Wqq, dim=20, tol=0)
        np.testing.assert_allclose(np.sort(e0.eigenvalues[0]), ref, atol=1e-10)


def test_sparse_solver_matches_dense_on_a_well_separated_spectrum():
    # a ring-like graph (spatial k-NN on a curve) has a spread-out bottom spectrum
    rng = np.random.default_rng(4)
    t = np.linspace(0, 2 * np.pi, 700, endpoint=False) + rng.uniform(-2e-3, 2e-3, 700)
    W = emb.within_query_affinity(np.c_[np.cos(t), np.sin(t)] * 100, 6)
    from scipy.sparse.csgraph import connected_components
    assert connected_components(W)[0] == 1
    lam, z = emb._solve_component(W.tocsr(), 10, tol=1e-8)
    d = np.asarray(W.sum(1)).ravel()
    Wd = W.toarray()
    ref = scipy.linalg.eigh(np.diag(d) - Wd, np.diag(d), eigvals_only=True)[1:11]
    # ARPACK runs on a float32 operator: eigenvalues to ~1e-7 absolute
    np.testing.assert_allclose(np.sort(lam), ref, rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(z.T @ (d[:, None] * z), np.eye(10), atol=1e-8)
    np.testing.assert_allclose(z.T @ d, 0.0, atol=1e-8)


def test_default_tolerance_gives_ritz_pairs_within_tolerance():
    """At the default (loose) ARPACK tolerance the vectors still satisfy the constraints to
    rounding, are Ritz pairs of the symmetric problem with residuals within the tolerance, and
    (min-max) their Ritz values bound the true eigenvalues from above."""
    rng = np.random.default_rng(5)
    W_qd = _random_bipartite(rng, 400, 400, 6)
    e = emb.joint_embedding(W_qd, None, dim=30)
    W = _blocks(W_qd)
    d = W.sum(1)
    Z = np.vstack([e.zq, e.zd])
    np.testing.assert_allclose(Z.T @ (d[:, None] * Z), np.eye(30), atol=1e-9)
    np.testing.assert_allclose(Z.T @ d, 0.0, atol=1e-9)
    Y = Z * np.sqrt(d)[:, None]                                # y = D^1/2 z, orthonormal
    M = W / np.sqrt(np.outer(d, d))
    mu = 1.0 - e.eigenvalues[0]
    res = np.linalg.norm(M @ Y - Y * mu, axis=0)
    assert res.max() <= 1.5 * emb.EIG_TOL * np.abs(mu).max()
    ref = scipy.linalg.eigh(np.diag(d) - W, np.diag(d), eigvals_only=True)[1:31]
    assert (np.sort(e.eigenvalues[0]) >= ref - 1e-9).all()


def test_components_are_embedded_separately_and_never_matched_across():
    A = _random_bipartite(np.random.default_rng(3), 30, 30, 3).toarray()
    B = _random_bipartite(np.random.default_rng(4), 25, 25, 3).toarray()
    W_qd = sp.csr_matrix(scipy.linalg.block_diag(A, B))
    e = emb.joint_embedding(W_qd, None, dim=10)
    assert len(e.eigenvalues) == 2
    assert set(e.comp_q[:30]) == set(e.comp_d[:30]) and set(e.comp_q[30:]) == set(e.comp_d[30:])
    assert e.comp_q[0] != e.comp_q[30]
    from egoreg_ros.matchers.embedding.assignment import embedding_distances
    dist = embedding_distances(e.zq, e.zd, e.comp_q, e.comp_d)
    assert np.isinf(dist[:30, 30:]).all() and np.isinf(dist[30:, :30]).all()
    assert np.isfinite(dist[:30, :30]).all()


def test_isolated_nodes_are_left_out():
    W_qd = sp.csr_matrix(np.array([[1.0, 0.5, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    e = emb.joint_embedding(W_qd, None, dim=5)
    assert e.comp_q[2] == -1 and e.comp_d[2] == -1
    assert np.isnan(e.zq[2]).all()


def test_subspace_agreement_is_one_for_a_converged_solver_and_measures_a_loose_one():
    """laplacian.subspace_agreement (bench speed --subspace): a tight ARPACK tolerance spans the
    exact (LAPACK) bottom subspace; the default loose one is compared on the same scale."""
    rng = np.random.default_rng(3)
    fq, fd = rng.standard_normal((300, 16)).astype(np.float32), rng.standard_normal((260, 16)).astype(np.float32)
    W = emb.cross_affinity(fq, fd, 6)
    tight = emb.subspace_agreement(W, None, dim=20, tol=1e-8)
    assert tight["nodes"] > emb.DENSE_SOLVER_MAX          # solved by ARPACK, not LAPACK
    assert tight["cos_exact"] > 0.99 and tight["cos_other_seed"] > 0.99
    assert abs(tight["lambda_max"] - tight["lambda_max_exact"]) < 1e-6
    loose = emb.subspace_agreement(W, None, dim=20, tol=0.1)
    assert 0.0 < loose["cos_exact"] <= 1.0 + 1e-9
    assert loose["lambda_max"] >= tight["lambda_max_exact"] - 1e-9   # Ritz values bound the exact ones
