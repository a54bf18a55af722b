"""Pruning features, blur measure and the linear classifier (egoreg_ros.frontend.pruning)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d

from egoreg_ros.frontend import pruning as P
from egoreg_ros.io.files import InputError
from egoreg_ros.synth.street import procedural_texture

from _synthetic import still_vs_fast_model, synthetic_features
from conftest import require_data


def cell(values: np.ndarray, c: int):
    """(magnitude histogram, orientation histogram) of grid cell c."""
    return values[16 * c:16 * c + 8], values[16 * c + 8:16 * c + 16]


# ---------------------------------------------------------------- histograms
def test_translation_histograms_by_hand():
    # flow (3, -4) px everywhere on a 48x36 grid: |v| = 5 px = 5/48 of the long side -> bin 6
    # ([0.08, 0.16)); direction atan2(-4, 3) = -53.1 deg -> bin 7 (centred on 315 deg)
    flow = np.zeros((36, 48, 2), np.float32)
    flow[..., 0], flow[..., 1] = 3.0, -4.0
    h = P.flow_histograms(flow)
    assert h.shape == (144,)
    for c in range(9):
        mag, ori = cell(h, c)
        np.testing.assert_allclose(mag, np.eye(8)[6], atol=1e-7)
        np.testing.assert_allclose(ori, np.eye(8)[7] * 5 / 48, rtol=1e-6, atol=1e-9)


def test_rotation_histograms_by_hand():
    # rotation by w = 0.06 rad about the centre (2.5, 2.5) of a 6x6 field: v = w (-(y-cy), x-cx);
    # every cell is 2x2 pixels; magnitudes divided by the long side (6)
    w = 0.06
    ys, xs = np.mgrid[0:6, 0:6].astype(np.float32)
    flow = np.stack([-w * (ys - 2.5), w * (xs - 2.5)], axis=-1)
    h = P.flow_histograms(flow)
    # top-left cell: offsets (-2.5|-1.5, -2.5|-1.5): directions 315, 329, 301, 315 deg -> bin 7;
    # |v|/6 = 0.035355, 0.029155 (twice), 0.021213, all in bin 4 = [0.02, 0.04)
    mag, ori = cell(h, 0)
    np.testing.assert_allclose(mag, [0, 0, 0, 0, 1, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(ori, [0, 0, 0, 0, 0, 0, 0, (0.035355 + 2 * 0.029155 + 0.021213) / 4],
                               atol=2e-6)
    # centre cell: offsets +-0.5: directions 315, 45, 225, 135 deg -> bins 7, 1, 5, 3;
    # |v|/6 = 0.0070711 each, bin 2 = [0.005, 0.01)
    mag, ori = cell(h, 4)
    np.testing.assert_allclose(mag, [0, 0, 1, 0, 0, 0, 0, 0], atol=1e-7)
    q = 0.0070711 / 4
    np.testing.assert_allclose(ori, [0, q, 0, q, 0, q, 0, q], atol=2e-7)
    # middle-right cell: offsets x-cx in (1.5, 2.5), y-cy in (-0.5, 0.5): directions 71.6, 78.7,
    # 108.4, 101.3 deg -> bin 2 (image "down"); |v|/6 = 0.015811 (bin 3) and 0.025495 (bin 4)
    mag, ori = cell(h, 5)
    np.testing.assert_allclose(mag, [0, 0, 0, 0.5, 0.5, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(ori, [0, 0, (2 * 0.015811 + 2 * 0.025495) / 4, 0, 0, 0, 0, 0], atol=2e-6)
    # bottom-middle cell mirrors the top-middle one: its flow points left (bin 4), the top's right (bin 0)
    assert np.argmax(cell(h, 7)[1]) == 4 and np.argmax(cell(h, 1)[1]) == 0


def test_cells_of_an_uneven_grid_cover_every_pixel():
    # 50x37: cells of unequal size; a flow that differs per cell shows each pixel counted once
    flow = np.zeros((37, 50, 2), np.float32)
    rows, cols = (np.arange(37) * 3) // 37, (np.arange(50) * 3) // 50
    flow[..., 0] = (1 + rows[:, None] * 3 + cols[None, :]).astype(np.float32)  # cell c: vx = c + 1
    h = P.flow_histograms(flow)
    for c in range(9):
        mag, ori = cell(h, c)
        assert mag.sum() == pytest.approx(1.0)
        assert ori[0] == pytest.approx((c + 1) / 50, rel=1e-6)


@pytest.mark.parametrize("shift, direction_bin", [((10, 0), 0), ((0, -10), 6)])
def test_farneback_features_of_a_translated_image(shift, direction_bin):
    rng = np.random.default_rng(3)
    tex = procedural_texture(560, 720, rng)
    sx, sy = shift
    prev = tex[40:520, 40:680]
    cur = tex[40 - sy:520 - sy, 40 - sx:680 - sx]  # content moves by +shift
    x = P.pruning_features(prev, cur)
    assert x.shape == (P.N_FEATURES,)
    expected = 10 / 640  # 10 px of a 640 px long side = 2.5 px at the 160 px flow resolution
    for c in range(9):
        mag, ori = cell(x, c)
        assert mag[3] > 0.8, (c, mag)                 # bin 3 = [0.01, 0.02) of the long side
        assert ori[direction_bin] > 0.9 * ori.sum()
        assert ori.sum() == pytest.approx(expected, rel=0.15)


# ---------------------------------------------------------------- blur
def blur_reference(gray: np.ndarray) -> float:
    """Crete-Roffet written out in float64 with scipy (independent of the cv2 integer version)."""
    f = gray.astype(np.float64)
    out = []
    for axis in (0, 1):
        b = uniform_filter1d(f, 9, axis=axis, mode="reflect")
        d_f = np.abs(np.diff(f, axis=axis))
        d_b = np.abs(np.diff(b, axis=axis))
        v = np.maximum(0, d_f - d_b)
        out.append((d_f.sum() - v.sum()) / d_f.sum())
    return max(out)


def test_blur_measure_matches_reference():
    rng = np.random.default_rng(0)
    img = procedural_texture(120, 160, rng)
    for sigma in (0, 1.5):
        g = cv2.GaussianBlur(img, (0, 0), sigma) if sigma else img
        assert P.blur_measure(g) == pytest.approx(blur_reference(g), abs=1e-9)


def _assert_monotonic_blur(img):
    # up to sigma = 4 px; beyond that, 8-bit quantisation of a very smooth image makes the
    # measure level off (see pruning.blur_measure)
    values = [P.blur_measure(img)] + [P.blur_measure(cv2.GaussianBlur(img, (0, 0), s))
                                      for s in (0.5, 1, 1.5, 2, 3, 4)]
    assert all(0.0 <= v <= 1.0 for v in values)
    assert all(b > a for a, b in zip(values, values[1:])), values
    return values


def test_blur_measure_increases_with_gaussian_blur_real_image(shared_data):
    img = cv2.imread(str(require_data(shared_data / "video" / "kitti-snippet-1" / "images" / "000000.png")), 0)
    assert img is not None
    values = _assert_monotonic_blur(img)
    assert values[-1] - values[0] > 0.4


def test_blur_measure_increases_with_gaussian_blur_texture():
    _assert_monotonic_blur(procedural_texture(240, 320, np.random.default_rng(1)))


def test_blur_measure_uniform_image_is_maximal():
    assert P.blur_measure(np.full((20, 30), 128, np.uint8)) == 1.0


# ---------------------------------------------------------------- classifier
def test_classifier_separates_still_from_fast_turn():
    X_still, v_still = synthetic_features(10, 0.0)
    X_fast, v_fast = synthetic_features(11, 250.0)
    assert np.all(v_still < 1e-6) and np.all(np.abs(v_fast - 250) < 1)  # labels by construction
    X = np.concatenate([X_still, X_fast])
    y = np.r_[np.zeros(len(X_still)), np.ones(len(X_fast))]
    model = P.LinearClassifier().fit(X, y)
    # held out: other textures and another fast speed
    Xt_still, _ = synthetic_features(20, 0.0, n_frames=6)
    Xt_fast, _ = synthetic_features(21, -180.0, n_frames=6)
    assert np.all(model.predict_proba(Xt_still)[:, 1] < 0.5)
    assert np.all(model.predict_proba(Xt_fast)[:, 1] > 0.5)
    np.testing.assert_array_equal(model.predict(Xt_fast), 1)


def test_one_vs_all_three_classes():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [4, 0], [0, 4]], float)
    X = np.concatenate([c + rng.normal(0, 0.5, (60, 2)) for c in centres])
    y = np.repeat([0, 1, 2], 60)
    m = P.LinearClassifier(l2=1e-3).fit(X, y)
    assert m.weights.shape == (3, 2)
    proba = m.predict_proba(centres)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(np.argmax(proba, axis=1), [0, 1, 2])
    assert np.mean(m.predict(X) == y) > 0.95


def test_logistic_fit_matches_direct_minimisation():
    # the binary model minimises the balanced, L2-regularised logistic loss: compare with scipy
    # minimising the same objective written independently (plain loops over the samples)
    from scipy.optimize import minimize
    rng = np.random.default_rng(1)
    X = np.concatenate([rng.normal(0, 1, (30, 3)), rng.normal(1.5, 1, (10, 3))])
    y = np.r_[np.zeros(30), np.ones(10)].astype(int)
    m = P.LinearClassifier(l2=0.1).fit(X, y)
    Z = (X - X.mean(0)) / X.std(0)

    def objective(theta):
        w, b = theta[:3], theta[3]
        total = 0.0
        for z, label in zip(Z, y):
            t = 1 if label == 1 else -1
            weight = 0.5 / 10 if label == 1 else 0.5 / 30
            total += weight * math.log1p(math.exp(-t * (z @ w + b)))
        return total + 0.05 * w @ w

    ref = minimize(objective, np.zeros(4), method="Nelder-Mead",
                   options={"xatol": 1e-8, "fatol": 1e-12, "maxiter": 20000}).x
    np.testing.assert_allclose(np.r_[m.weights[0], m.bias], ref, atol=2e-3)


def test_save_load_roundtrip_and_errors(tmp_path):
    rng = np.random.default_rng(2)
    X = rng.normal(size=(40, P.N_FEATURES))
    y = (X[:, 0] + 0.3 * X[:, 144] > 0).astype(int)
    m = P.LinearClassifier().fit(X, y)
    m.note = "unit test data"
    path = tmp_path / "m.npz"
    m.save(path)
    m2 = P.LinearClassifier.load(path)
    np.testing.assert_allclose(m2.predict_proba(X), m.predict_proba(X))
    assert m2.note == "unit test data" and m2.feature_spec == P.FEATURE_SPEC and m2.threshold == 0.5
    # an older format version and other features are refused with a clear message
    with np.load(path) as z:
        data = dict(z)
    np.savez(tmp_path / "old.npz", **{**data, "format_version": np.int64(0)})
    with pytest.raises(InputError, match="format version 0"):
        P.LinearClassifier.load(tmp_path / "old.npz")
    np.savez(tmp_path / "other.npz", **{**data, "feature_spec": np.str_("pruning-v0")})
    with pytest.raises(InputError, match="retrain"):
        P.LinearClassifier.load(tmp_path / "other.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read"):
        P.LinearClassifier.load(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="not found"):
        P.LinearClassifier.load(tmp_path / "missing.npz")


# ---------------------------------------------------------------- the stream
def test_frame_pruner_stream(tmp_path):
    still_vs_fast_model().save(tmp_path / "m.npz")
    pruner = P.FramePruner(tmp_path / "m.npz")
    tex = procedural_texture(300, 400, np.random.default_rng(5))
    d0 = pruner.update(tex[:240, :320])
    assert d0 == P.PruneDecision(True, 0.0, "first frame")
    d1 = pruner.update(tex[:240, :320])           # no motion, sharp
    assert d1.keep and d1.reason == "stable" and d1.score < 0.5
    d2 = pruner.update(tex[40:280, 60:380])       # a 60 px jump
    assert not d2.keep and d2.reason.startswith("unstable") and d2.score >= 0.5
    # a frame of another size restarts the stream
    assert pruner.update(tex[:200, :300]).reason == "first frame"
    # a BGR frame is accepted
    assert pruner.update(cv2.cvtColor(tex[:200, :300], cv2.COLOR_GRAY2BGR)).keep


def test_default_model_is_shipped_and_loads():
    path = P.default_model_path()
    assert path.is_file(), path
    m = P.LinearClassifier.load(path)
    assert m.note and m.classes.tolist() == [0, 1]
    repo_copy = path.parents[2] / "config" / "pruning.npz"
    if repo_copy.is_file():  # in a checkout: the package-data file is config/pruning.npz
        assert repo_copy.read_bytes() == path.read_bytes()
    # the shipped model (trained on synth labels: unstable above 8 px of motion) keeps a sharp frame
    # moved by 1 px and prunes a 10 px diagonal jump; the first frame of a stream is always kept,
    # so the decisions scored are the second and third (measured scores 0.0 and 1.0)
    pruner = P.FramePruner()
    tex = procedural_texture(300, 400, np.random.default_rng(5))
    assert pruner.update(tex[:240, :320]).reason == "first frame"
    still = pruner.update(tex[1:241, 1:321])
    assert still.keep and still.reason == "stable", still
    jump = pruner.update(tex[11:251, 11:331])
    assert not jump.keep and jump.reason.startswith("unstable"), jump


# ---------------------------------------------------------------- v2: photometric and frame-rate robustness
def test_flow_is_expressed_per_nominal_frame_interval():
    """Features of a pair 0.1 s apart (10 Hz) are those of the same flow divided by 3 (the
    nominal interval is 1/30 s), computed here independently from the flow field."""
    tex = procedural_texture(300, 400, np.random.default_rng(7))
    a, b = tex[:240, :320], tex[6:246, 9:329]
    flow = P.farneback_flow(P.flow_input(a), P.flow_input(b))
    x10 = P.pruning_features(a, b, dt=0.1)
    np.testing.assert_allclose(x10[:144], P.flow_histograms(flow / 3.0), atol=1e-6)
    np.testing.assert_allclose(P.pruning_features(a, b)[:144], P.flow_histograms(flow), atol=1e-6)
    np.testing.assert_allclose(P.pruning_features(a, b, dt=1 / 30)[:144], P.flow_histograms(flow), atol=1e-6)
    assert P.interval_scale(None) == 1.0 and P.interval_scale(0.0) == 1.0 and P.interval_scale(-1) == 1.0
    assert P.interval_scale(10.0) == 1 / P.MAX_RATE_SCALE and P.interval_scale(1e-4) == P.MAX_RATE_SCALE


def test_pruner_takes_the_interval_from_the_stamps(tmp_path):
    still_vs_fast_model().save(tmp_path / "m.npz")
    pruner = P.FramePruner(tmp_path / "m.npz")
    tex = procedural_texture(300, 400, np.random.default_rng(8))
    a, b = tex[:240, :320], tex[4:244, 6:326]
    pruner.update(a, 5.0)
    pruner.update(b, 5.2)                        # 0.2 s later: flow / 6
    np.testing.assert_allclose(pruner.last_features, P.pruning_features(a, b, dt=0.2), atol=1e-6)
    pruner.reset()
    pruner.update(a)
    pruner.update(b)                             # no stamps: nominal interval
    np.testing.assert_allclose(pruner.last_features, P.pruning_features(a, b), atol=1e-6)


def test_flow_input_removes_brightness_and_gain():
    """The flow sees the local-contrast image: a frame at a quarter of the brightness (a
    night exposure) gives nearly the same flow input, so nearly the same motion features."""
    tex = procedural_texture(300, 400, np.random.default_rng(9)).astype(np.float32)
    a, b = tex[:240, :320], tex[3:243, 2:322]
    dark = lambda x: np.clip(np.rint(x * 0.25), 0, 255).astype(np.uint8)   # noqa: E731
    day = P.pruning_features(a.astype(np.uint8), b.astype(np.uint8))[:144]
    night = P.pruning_features(dark(a), dark(b))[:144]
    raw_flow = lambda u, v: P.flow_histograms(P.farneback_flow(P.downscale_long_side(u), P.downscale_long_side(v)))  # noqa: E731
    raw_gap = np.abs(raw_flow(a.astype(np.uint8), b.astype(np.uint8)) - raw_flow(dark(a), dark(b))).sum()
    assert np.abs(day - night).sum() < 0.5 * raw_gap
