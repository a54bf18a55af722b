"""Context descriptors: the Log-Euclidean map, dense SIFT, the shipped PCA basis."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from egoreg_ros.features import context as ctx
from egoreg_ros.features.context_basis import fit_basis, synthetic_image


def _random_spd(rng, d, n=1):
    A = rng.standard_normal((n, d, d))
    return A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(d)


def test_vec_I_by_hand():
    W = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 6.0]])
    r2 = math.sqrt(2.0)
    expected = [1.0, r2 * 2.0, r2 * 3.0, 4.0, r2 * 5.0, 6.0]
    np.testing.assert_allclose(ctx.vec_I(W), expected)
    # the sqrt(2) weighting makes it an isometry: |vec_I(W)| = |W|_F
    rng = np.random.default_rng(0)
    S = _random_spd(rng, 7, 5)
    np.testing.assert_allclose(np.linalg.norm(ctx.vec_I(S), axis=1), np.linalg.norm(S, axis=(1, 2)))


def test_logm_spd_matches_scipy_logm():
    rng = np.random.default_rng(1)
    C = _random_spd(rng, 16, 4)
    ours = ctx.logm_spd(C)
    for k in range(4):
        np.testing.assert_allclose(ours[k], scipy.linalg.logm(C[k]).real, atol=1e-9)


def test_log_euclidean_vectors_against_independent_computation():
    rng = np.random.default_rng(2)
    samples = rng.standard_normal((3, 25, 6)) * rng.uniform(0.5, 2.0, 6)
    reg = 1e-2
    got = ctx.log_euclidean_vectors(samples, reg)
    for k in range(3):
        C = np.cov(samples[k], rowvar=False)                    # 1/(N-1), as the paper
        C = C + reg * np.trace(C) / 6 * np.eye(6)
        L = scipy.linalg.logm(C).real
        iu, ju = np.triu_indices(6)
        want = L[iu, ju] * np.where(iu == ju, 1.0, math.sqrt(2.0))
        np.testing.assert_allclose(got[k], want, rtol=1e-4, atol=1e-5)


def test_regularisation_is_relative_to_trace():
    C = np.diag([4.0, 2.0, 0.0])                               # rank deficient
    R = ctx.regularize(C, 0.03)                                 # lambda = 0.03 * 6 / 3
    np.testing.assert_allclose(np.diag(R), [4.06, 2.06, 0.06], rtol=1e-9)
    # scale covariance: log(aC) = log(C) + log(a) I, so only the diagonal shifts
    rng = np.random.default_rng(3)
    s = rng.standard_normal((1, 30, 4))
    a, b = ctx.log_euclidean_vectors(s), ctx.log_euclidean_vectors(3.0 * s)
    iu, ju, _ = ctx.vec_upper_indices(4)
    off = iu != ju
    np.testing.assert_allclose(a[0, off], b[0, off], atol=1e-5)
    np.testing.assert_allclose(b[0, ~off] - a[0, ~off], 2 * math.log(3.0), atol=1e-5)


def _brute_force_cell(gray, cx, cy, cell, level):
    """One dense-SIFT cell histogram by explicit per-pixel soft binning (independent of
    the channel-map implementation): triangular spatial weights, linear orientation bins."""
    import cv2
    octave, cell_local = ctx.DenseSift.level_geometry(level)
    img = gray.astype(np.float32) / 255.0
    for _ in range(octave):
        img = cv2.pyrDown(img)
    sigma = cell_local / 3.0
    if sigma > 0.5:
        img = cv2.GaussianBlur(img, (0, 0), math.sqrt(sigma ** 2 - 0.25))
    gy, gx = np.gradient(img.astype(np.float64))
    mag = np.hypot(gx, gy)
    ang = np.mod(np.arctan2(gy, gx), 2 * math.pi)
    hist = np.zeros(8)
    r = int(math.ceil(cell_local))
    for y in range(int(cy) - r, int(cy) + r + 1):
        for x in range(int(cx) - r, int(cx) + r + 1):
            wy = max(0.0, 1 - abs(y - cy) / cell_local)
            wx = max(0.0, 1 - abs(x - cx) / cell_local)
            t = ang[y, x] * 8 / (2 * math.pi)
            b0 = int(math.floor(t)) % 8
            f = t - math.floor(t)
            hist[b0] += wx * wy * mag[y, x] * (1 - f)
            hist[(b0 + 1) % 8] += wx * wy * mag[y, x] * f
    return hist


def test_dense_sift_cell_histograms_match_brute_force():
    gray = synthetic_image(np.random.default_rng(5), 96, 96)
    ds = ctx.DenseSift(gray)
    for level in (0, 1, 3):
        ch = ds.channels(level)
        octave, cell = ds.level_geometry(level)
        cy, cx = ch.shape[1] // 2, ch.shape[2] // 2
        want = _brute_force_cell(gray, cx, cy, cell, level)
        got = ch[:, cy, cx]
        # identical up to the kernel's normalisation
        np.testing.assert_allclose(got / got.sum(), want / want.sum(), atol=2e-3)


def test_roi_descriptors_are_unit_rootsift_and_tile_the_roi():
    gray = synthetic_image(np.random.default_rng(6), 200, 200)
    ds = ctx.DenseSift(gray)
    d = ds.roi_descriptors(np.array([[100.0, 100.0], [60.0, 140.0]]), np.array([48.0, 96.0]))
    assert d.shape == (2, ctx.GRID * ctx.GRID, 128)
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 1.0, atol=1e-4)
    assert (d >= 0).all()


def test_context_is_invariant_to_affine_intensity_change_and_translation():
    rng = np.random.default_rng(7)
    gray = synthetic_image(rng, 240, 240)
    cd = ctx.ContextDescriptor()
    kp = rng.uniform(60, 180, (20, 2)).astype(np.float32)
    sc = rng.uniform(1.0, 2.0, 20).astype(np.float32)
    base = cd.compute(gray, kp, sc)
    # gain + offset: gradients scale, normalised descriptors do not change (exactly, without
    # 8-bit quantisation; up to quantisation noise in 8 bits)
    d_gain = np.linalg.norm(cd.compute(gray.astype(np.float32) * 0.3 + 20, kp, sc) - base, axis=1)
    darker = np.clip(gray.astype(np.float32) * 0.5 + 10, 0, 255).astype(np.uint8)
    d_8bit = np.linalg.norm(cd.compute(darker, kp, sc) - base, axis=1)
    moved = np.roll(np.roll(gray, 7, axis=1), 5, axis=0)
    d_mov = np.linalg.norm(cd.compute(moved, kp + [7, 5], sc) - base, axis=1)
    # distances between different keypoints' contexts, for scale
    others = np.linalg.norm(base[:, None] - base[None], axis=2)[~np.eye(20, dtype=bool)]
    np.testing.assert_allclose(d_gain, 0.0, atol=2e-3)
    assert np.median(d_8bit) < 0.2 * np.median(others)
    np.testing.assert_allclose(d_mov, 0.0, atol=1e-3)


def test_context_dimension_and_roi_scale_validation():
    cd = ctx.ContextDescriptor()
    assert cd.dim == cd.basis.dim * (cd.basis.dim + 1) // 2 == 136
    np.testing.assert_allclose(cd.roi_side([1.0, 2.0]), [24.0, 48.0])
    np.testing.assert_allclose(ctx.ContextDescriptor(roi_scale=1.5).roi_side([2.0]), [72.0])
    with pytest.raises(ValueError):
        ctx.ContextDescriptor(roi_scale=0)
    empty = cd.compute(np.zeros((50, 50), np.uint8), np.zeros((0, 2)), np.zeros(0))
    assert empty.shape == (0, 136)


def test_shipped_basis_is_orthonormal_whitening_from_synthetic_images():
    b = ctx.load_basis()
    assert b.components.shape == (16, 128)
    np.testing.assert_allclose(b.components @ b.components.T, np.eye(16), atol=1e-5)
    assert (np.diff(b.variances) <= 0).all() and (b.variances > 0).all()
    assert "procedurally generated" in b.note and "no benchmark data" in b.note


def test_basis_fit_is_deterministic():
    a = fit_basis(dim=8, n_images=4, per_image=50, seed=3)
    b = fit_basis(dim=8, n_images=4, per_image=50, seed=3)
    np.testing.assert_array_equal(a.components, b.components)
    # whitening: projected training-like samples have unit variance per component
    from egoreg_ros.features.context_basis import sample_dense_descriptors
    x = sample_dense_descriptors(4, 50, seed=3)
    A, off = a.projection()
    y = x.astype(np.float32) @ A - off
    np.testing.assert_allclose(y.var(axis=0, ddof=1), 1.0, rtol=1e-3)
