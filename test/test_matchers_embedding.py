"""The paper's matchers (torki, eq4, sp, sp_temp) on synthetic pairs with exact ground truth."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from _embedding_scene import correct_matches, night, pan_sequence, random_homography, scene_image, warped_night_pair
from egoreg_ros.features.base import Features, l2_normalize
from egoreg_ros.features.sift import SiftExtractor
from egoreg_ros.matchers import DbImage, QueryFrame, SequenceRequiredError, get_matcher
from egoreg_ros.frontend.window import Tracks
from conftest import require_data

EXTRACTOR = SiftExtractor(max_keypoints=600)


def _oracle(kp1, kp2, H, tol=3.0) -> int:
    p = cv2.perspectiveTransform(np.asarray(kp1, np.float64).reshape(1, -1, 2), H)[0]
    return int((cKDTree(kp2).query(p)[0] < tol).sum())


@pytest.fixture(scope="module")
def night_pair():
    a, b, H = warped_night_pair(0)
    fa, fb = EXTRACTOR.extract(a), EXTRACTOR.extract(b)
    return a, b, H, fa, fb


def _score(method, a, b, H, fa, fb, **conf):
    m = get_matcher(method, **conf)
    pairs = m.match(QueryFrame(a, fa), DbImage("b", fb, np.arange(len(fb)), image=b))
    ok = correct_matches(fa.keypoints[pairs[:, 0]], fb.keypoints[pairs[:, 1]], H)
    return pairs, int(ok.sum()), _oracle(fa.keypoints, fb.keypoints, H)


# Measured on this pair (600 SIFT keypoints, homography + gamma 1.5, gain 0.45, noise): of the
# ~390 correspondences that have a keypoint within 3 px in both images, torki and eq4 recover
# 81-86% at 86% precision, sp 62-66% at 87-91% (fewer, more precise matches: the spatial term
# ties neighbouring query keypoints together), sift 90% at 97%. Bars are set below those with
# margin for platform differences.
@pytest.mark.parametrize("method, recall, precision", [("torki", 0.7, 0.75), ("eq4", 0.7, 0.75), ("sp", 0.5, 0.75)])
def test_embedding_matchers_recover_correspondences_across_illumination_change(night_pair, method, recall, precision):
    a, b, H, fa, fb = night_pair
    pairs, correct, oracle = _score(method, a, b, H, fa, fb)
    assert oracle > 300
    assert correct >= recall * oracle
    assert correct >= precision * len(pairs)
    # one-to-one
    assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))


def test_embedding_seed_reaches_the_eigensolver_and_every_seed_is_as_good(night_pair):
    """``embedding_seed`` (LocalizerConfig) is the eigensolver's start vector: the same seed gives
    the same matches; other seeds give other matches (the loose ARPACK tolerance: see
    docs/BENCHMARKS.md, seed replicates) of the same quality, within the bars above."""
    from egoreg_ros.config import LocalizerConfig
    from egoreg_ros.matchers import matcher_for_config
    assert matcher_for_config(LocalizerConfig(method="eq4", embedding_seed=3)).conf["embedding_seed"] == 3
    assert matcher_for_config(LocalizerConfig(method="eq4", embedding_eig_tol=1e-3)).conf["eig_tol"] == 1e-3
    a, b, H, fa, fb = night_pair
    runs = {seed: _score("eq4", a, b, H, fa, fb, embedding_seed=seed) for seed in (0, 1, 2)}
    again, _, _ = _score("eq4", a, b, H, fa, fb, embedding_seed=1)
    np.testing.assert_array_equal(again, runs[1][0])
    for pairs, correct, oracle in runs.values():
        assert correct >= 0.7 * oracle and correct >= 0.75 * len(pairs)


def _repeated_tiles(seed, tile=28, reps=40):
    """A scene with one 28 px patch pasted 40 times over different surroundings: the SIFT
    descriptors of the copies agree, their context (a 24 sigma RoI of dense SIFT) does not."""
    rng = np.random.default_rng(seed)
    img = scene_image(seed)
    t = scene_image(seed + 100)[100:100 + tile, 100:100 + tile]
    h, w = img.shape
    for _ in range(reps):
        x, y = rng.integers(20, w - tile - 20), rng.integers(20, h - tile - 20)
        img[y:y + tile, x:x + tile] = t
    return img


@pytest.mark.slow
def test_context_term_makes_eq4_better_than_torki_on_repeated_structure():
    """Eq. 4 differs from Torki et al. only by the context affinity R. On a scene with repeated
    patches, eq4 must beat torki, and eq4 fed the database contexts of other keypoints (rows
    permuted) must lose that gain: a context term with no effect fails here. Measured over
    seeds 0-2 (correct matches): eq4 1010, torki 976, eq4 with permuted contexts 946."""
    totals = {"torki": 0, "eq4": 0, "eq4_permuted": 0}
    for seed in range(3):
        a = _repeated_tiles(seed)
        H = random_homography(seed, (640, 480), 0.04)
        b = night(cv2.warpPerspective(a, H, (640, 480), borderMode=cv2.BORDER_REFLECT), seed)
        fa, fb = EXTRACTOR.extract(a), EXTRACTOR.extract(b)
        for method in ("torki", "eq4"):
            m = get_matcher(method)
            db = DbImage("b", fb, np.arange(len(fb)), image=b)
            pairs = m.match(QueryFrame(a, fa), db)
            totals[method] += int(correct_matches(fa.keypoints[pairs[:, 0]], fb.keypoints[pairs[:, 1]], H).sum())
        ctx = db.extras[m.context_key]
        permuted = DbImage("b", fb, np.arange(len(fb)),
                           extras={m.context_key: ctx[np.random.default_rng(0).permutation(len(ctx))]})
        pairs = m.match(QueryFrame(a, fa), permuted)
        totals["eq4_permuted"] += int(correct_matches(fa.keypoints[pairs[:, 0]], fb.keypoints[pairs[:, 1]], H).sum())
    assert totals["eq4"] > totals["torki"], totals
    assert totals["eq4"] >= totals["eq4_permuted"] + 30, totals


@pytest.mark.slow
def test_real_image_pair(shared_data):
    """A real facade warped + darkened. Measured: torki 46% of the oracle at 66% precision,
    eq4 49% / 66%, sp 39% / 77% (sift 55% / 78%): repeated windows make this harder."""
    img = cv2.imread(str(require_data(shared_data / "registration" / "castle-P30" / "images" / "0000.jpg")), cv2.IMREAD_GRAYSCALE)
    a = cv2.resize(img, (640, 427), interpolation=cv2.INTER_AREA)
    H = random_homography(3, (640, 427))
    b = night(cv2.warpPerspective(a, H, (640, 427), borderMode=cv2.BORDER_REFLECT), 3)
    fa, fb = EXTRACTOR.extract(a), EXTRACTOR.extract(b)
    for method, recall, precision in (("torki", 0.35, 0.55), ("eq4", 0.35, 0.55), ("sp", 0.3, 0.65)):
        pairs, correct, oracle = _score(method, a, b, H, fa, fb)
        assert correct >= recall * oracle and correct >= precision * len(pairs), method


def test_stored_db_context_gives_the_same_matches(night_pair):
    """Stored (float16) database contexts give the matches of contexts computed on the fly."""
    a, b, H, fa, fb = night_pair
    m = get_matcher("eq4")
    stored = DbImage("b", fb, np.arange(len(fb)), extras=m.db_extras(b, fb))
    ctx = stored.extras[m.context_key]
    assert ctx.shape == (len(fb), 136) and ctx.dtype == np.float16
    from_image = DbImage("b", fb, np.arange(len(fb)), image=b)
    s1 = set(map(tuple, m.match(QueryFrame(a, fa), stored)))
    s2 = set(map(tuple, m.match(QueryFrame(a, fa), from_image)))
    np.testing.assert_allclose(from_image.extras[m.context_key], ctx, rtol=2e-3, atol=2e-3)
    assert len(s1 & s2) >= 0.95 * max(len(s1), len(s2))
    with pytest.raises(ValueError, match="context"):
        m.match(QueryFrame(a, fa), DbImage("b", fb, np.arange(len(fb))))
    assert get_matcher("torki").db_extras(b, fb) == {}


def test_db_side_restricted_to_keypoints_with_3d_points(night_pair):
    a, b, H, fa, fb = night_pair
    ids = np.where(np.arange(len(fb)) % 2 == 0, np.arange(len(fb)), -1)
    pairs = get_matcher("eq4").match(QueryFrame(a, fa), DbImage("b", fb, ids, image=b))
    assert len(pairs) > 50 and (ids[pairs[:, 1]] >= 0).all()


def test_feature_agnostic_with_learned_like_descriptors(night_pair):
    """A stand-in for XFeat: 64-d descriptors (a fixed random projection of the SIFT ones) and
    no per-keypoint scale (a constant nominal one, as the XFeat extractor sets)."""
    a, b, H, fa, fb = night_pair
    A = np.random.default_rng(0).standard_normal((128, 64)).astype(np.float32)

    def learned(f):
        return Features(f.keypoints, np.full(len(f), 2.0, np.float32), np.zeros(len(f), np.float32),
                        l2_normalize(f.descriptors @ A), f.scores, f.image_size, "xfeat")
    m = get_matcher("eq4", features="xfeat")
    assert m.feature_kind == "xfeat"
    ga, gb = learned(fa), learned(fb)
    pairs = m.match(QueryFrame(a, ga), DbImage("b", gb, np.arange(len(gb)), image=b))
    ok = correct_matches(ga.keypoints[pairs[:, 0]], gb.keypoints[pairs[:, 1]], H)
    assert ok.sum() >= 0.5 * _oracle(fa.keypoints, fb.keypoints, H)
    with pytest.raises(ValueError):
        get_matcher("eq4", features="orb")


def _sequence_case(K=4, step=(3, 2)):
    """Newest frame of a panning sequence (query, with exact tracks) and a warped night copy."""
    frames, offsets = pan_sequence(scene_image(5, (700, 520)), K + 1, step)
    cur = frames[-1]
    f = EXTRACTOR.extract(cur)
    positions = np.stack([f.keypoints + (offsets[-1] - offsets[-1 - p]) for p in range(K + 1)]).astype(np.float32)
    H = random_homography(11, cur.shape[::-1])
    db = night(cv2.warpPerspective(cur, H, cur.shape[::-1], borderMode=cv2.BORDER_REFLECT), 11)
    return cur, f, positions, db, H, frames


def test_sp_temp_needs_a_sequence_and_discards_untracked_keypoints():
    cur, f, positions, db_img, H, _ = _sequence_case()
    fd = EXTRACTOR.extract(db_img)
    m = get_matcher("sp_temp")
    db = DbImage("db", fd, np.arange(len(fd)), image=db_img)
    with pytest.raises(SequenceRequiredError):
        m.match(QueryFrame(cur, f), db)
    # a window of the current frame only (stream start, restart): no temporal term, i.e. sp
    alone = m.match(QueryFrame(cur, f, tracks=Tracks(positions[:1], np.ones(len(f), bool))), db)
    assert m.last_window == (0, len(f))
    assert np.array_equal(alone, get_matcher("sp").match(QueryFrame(cur, f), db))
    valid = np.ones(len(f), bool)
    valid[::3] = False                                           # a third not tracked through
    pos = positions.copy()
    pos[2:, ~valid] = np.nan
    pairs = m.match(QueryFrame(cur, f, tracks=Tracks(pos, valid)), db)
    assert len(pairs) > 50 and valid[pairs[:, 0]].all()
    ok = correct_matches(f.keypoints[pairs[:, 0]], fd.keypoints[pairs[:, 1]], H)
    assert ok.mean() > 0.75
    assert m.last_window == (4, int(valid.sum()))


def test_sp_temp_shortens_the_window_when_tracks_are_lost():
    cur, f, positions, db_img, H, _ = _sequence_case()
    fd = EXTRACTOR.extract(db_img)
    pos = positions.copy()
    pos[2:, 40:] = np.nan                                        # only 40 survive past frame T-1
    valid = np.zeros(len(f), bool)
    valid[:40] = True
    m = get_matcher("sp_temp", min_tracked=64)
    pairs = m.match(QueryFrame(cur, f, tracks=Tracks(pos, valid)), DbImage("db", fd, np.arange(len(fd)), image=db_img))
    assert m.last_window == (1, len(f))
    assert len(pairs) > 50


def test_sp_temp_with_tracks_from_the_window():
    from egoreg_ros.frontend.window import tracks_through
    cur, f, positions, db_img, H, frames = _sequence_case()
    tracks = tracks_through(list(frames), f.keypoints)
    ok = tracks.valid
    assert ok.mean() > 0.8
    err = np.linalg.norm(tracks.positions[:, ok] - positions[:, ok], axis=2)
    assert np.median(err) < 0.2


def test_graph_keypoints_parameter_caps_both_sides():
    from egoreg_ros.config import LocalizerConfig
    from egoreg_ros.matchers import matcher_for_config
    m = matcher_for_config(LocalizerConfig(method="sp_temp", graph_keypoints=256))
    assert m.conf["max_query_keypoints"] == 256 and m.conf["max_db_keypoints"] == 256
    assert matcher_for_config(LocalizerConfig(method="eq4")).conf["max_db_keypoints"] == 1024
    # an explicit override (egoreg match --graph-keypoints) still wins
    assert matcher_for_config(LocalizerConfig(method="eq4"), max_query_keypoints=0).conf["max_query_keypoints"] == 0


def test_tracking_the_strongest_first_gives_the_same_matches():
    """The localizer tracks only the 2 x cap strongest keypoints when enough of them survive
    (window.track_strongest): sp_temp's matches are exactly those of full tracking."""
    from egoreg_ros.frontend.window import SlidingWindow, track_strongest
    cur, f, _, db_img, H, frames = _sequence_case()
    win = SlidingWindow(length=len(frames) - 1, min_link_fraction=0.0)
    for fr in frames:
        win.push(fr)
    fd = EXTRACTOR.extract(db_img)
    db = DbImage("db", fd, np.arange(len(fd)), image=db_img)
    cap = 128
    assert len(f) > 2 * cap
    full = win.track(f.keypoints)
    part = track_strongest(win, f.keypoints, f.scores, cap)
    assert part.valid.sum() < full.valid.sum()                    # fewer tracked...
    np.testing.assert_array_equal(part.positions[:, part.valid], full.positions[:, part.valid])
    m_full = get_matcher("sp_temp", max_query_keypoints=cap, max_db_keypoints=cap)
    m_part = get_matcher("sp_temp", max_query_keypoints=cap, max_db_keypoints=cap)
    a = m_full.match(QueryFrame(cur, f, tracks=full), db)
    b = m_part.match(QueryFrame(cur, f, tracks=part), db)
    np.testing.assert_array_equal(a, b)                           # ...the same matches
    assert len(a) > 20
    # the strongest cannot be tracked (outside the image): everything is tracked
    kp = f.keypoints.copy()
    kp[np.argsort(-f.scores, kind="stable")[:2 * cap]] = -10.0
    fallback = track_strongest(win, kp, f.scores, cap)
    full_kp = win.track(kp)
    np.testing.assert_array_equal(fallback.valid, full_kp.valid)
    assert fallback.valid.sum() > cap
