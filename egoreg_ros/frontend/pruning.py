"""Frame pruning (paper Sec. 3, METHOD.md step 1): drop frames no local-feature matcher can use.

Per frame, a 145-value descriptor of apparent motion and blur:

* Farneback optical flow from the previous frame to this one, computed on both frames
  area-downscaled so that the longer side is :data:`FLOW_LONG_SIDE` (= 160) pixels (the paper
  fixes no resolution and full-resolution Farneback costs far more than a 30 Hz frame
  budget: at 640x480 on this machine ~4 ms at 160x120, ~18 ms at 320x240; averaging 4x4
  pixels also divides sensor noise by 4), then denoised and normalised (:func:`flow_input`: a
  sigma-1 Gaussian, then the frame's own mean and standard deviation mapped to 128 and 40):
  Farneback's constant-brightness model fails on raw night frames (dark, noisy, gamma, glare,
  exposure changing between frames), where the v1 features (raw downscaled frames) judged
  steady frames "unstable: motion" (a held-out night drive: 32 of 51; kitti-snippet-1 night
  with gamma 2.2 and noise: 11 of 51) and missed most head turns of dark noisy frames. A local
  normalisation (the window's 7x7 mean/std) was tried too and lost precision by day: it
  turns flat areas' noise into texture (config/PRUNING.md has the comparison).
* The flow is expressed per nominal frame interval (:data:`NOMINAL_FRAME_INTERVAL_S`, 1/30 s):
  multiplied by 1/30 s over the actual interval between the two frames when their stamps are
  known (the factor bounded to [1/4, 4]), so a 10 Hz camera's flow reads as the same head
  speed as a 30 Hz one's, not three times faster (blur, what pruning is for, follows the speed;
  a v1 model saw kitti-snippet-1 subsampled to 5 Hz as fast motion). Without stamps the frames
  are taken to be 1/30 s apart.
* The frame split into a 3x3 grid. Per cell, in row-major cell order (top-left,
  top-middle, ..., bottom-right), 16 values:
  - 8: histogram of the flow magnitude, as the fraction of the cell's pixels per bin.
    Magnitudes are measured as a fraction of the image's longer side (so they do not depend
    on the resolution the flow was computed at) and binned with the doubling edges
    :data:`MAGNITUDE_EDGES` (0, 1/400, 1/200, ..., 0.16, inf); at 640 px wide the edges are
    1.6, 3.2, 6.4, 12.8, 25.6, 51.2, 102.4 px.
  - 8: histogram of the flow orientation theta = atan2(vy, vx) (image axes: x right, y down)
    weighted by the magnitude: bin k collects the magnitudes of the pixels whose orientation
    lies in [45k - 22.5, 45k + 22.5) degrees, divided by the cell's pixel count (so bin k is
    the mean magnitude contribution of direction k, in the same fraction-of-long-side unit).
  That is values [16 c : 16 c + 8] = magnitude bins and [16 c + 8 : 16 c + 16] = orientation
  bins of cell c, 144 in all.
* Value 144: the Crete-Roffet no-reference blur measure (:func:`blur_measure`) of the frame
  at (at most) :data:`BLUR_LONG_SIDE` = 320 px on its longer side: blur is measured in pixels,
  so a fixed resolution keeps the value comparable across cameras (and bounds its cost); v1
  measured it at 640 px, where a night frame's sensor noise reads as sharpness (the area
  downscale halves it).

A linear one-vs-all classifier (:class:`LinearClassifier`: L2-regularised logistic
regression on standardised features, fitted with scipy) turns them into P(unstable);
:class:`FramePruner` runs it over a frame stream. The default weights are shipped as
``config/pruning.npz`` (see config/PRUNING.md) and looked up at :func:`default_model_path`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..io.files import InputError

FLOW_LONG_SIDE = 160
FLOW_DENOISE_SIGMA = 1.0          # Gaussian sigma (pixels at FLOW_LONG_SIDE) before the normalisation
NOMINAL_FRAME_INTERVAL_S = 1.0 / 30.0
MAX_RATE_SCALE = 4.0              # the interval scaling of the flow is bounded to [1/4, 4]
GRID = 3
N_BINS = 8
MAGNITUDE_EDGES = np.array([0.0, 1 / 400, 1 / 200, 1 / 100, 1 / 50, 1 / 25, 2 / 25, 4 / 25, np.inf])
# Farneback: pyr_scale, levels, winsize, iterations, poly_n, poly_sigma, flags
FARNEBACK_PARAMS = (0.5, 3, 15, 3, 5, 1.2, 0)
BLUR_FILTER_TAPS = 9  # Crete-Roffet's strong low-pass filter: 1/9 [1 ... 1]
BLUR_LONG_SIDE = 320
N_FLOW_FEATURES = GRID * GRID * 2 * N_BINS  # 144
N_FEATURES = N_FLOW_FEATURES + 1            # 145
# Written into every model: a model trained on other features is refused at load time.
FEATURE_SPEC = (f"pruning-v2 flow=farneback{FARNEBACK_PARAMS} long_side={FLOW_LONG_SIDE} "
                f"input=gauss{FLOW_DENOISE_SIGMA:g}+global_meanstd(128,40) per_interval={NOMINAL_FRAME_INTERVAL_S:.6f}s"
                f"(bound {MAX_RATE_SCALE:g}) "
                f"grid={GRID} bins={N_BINS} mag_edges=doubling(1/400..4/25)/long_side "
                f"orient=centred45 blur=crete-roffet{BLUR_FILTER_TAPS}@{BLUR_LONG_SIDE}")
MODEL_FORMAT_VERSION = 1
UNSTABLE = 1  # the label of unstable frames (labels.csv ``unstable`` column)


# ---------------------------------------------------------------- features
def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit grey view of a grey or BGR/BGRA image."""
    image = np.asarray(image)
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.ndim != 2 or image.size == 0:
        raise InputError(f"expected a non-empty grey or BGR image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {image.dtype}")
    return image


def downscale_long_side(gray: np.ndarray, long_side: int = FLOW_LONG_SIDE) -> np.ndarray:
    """Area-downscale so that the longer side is ``long_side`` (never upscales)."""
    h, w = gray.shape[:2]
    s = long_side / max(h, w)
    if s >= 1.0:
        return gray
    return cv2.resize(gray, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)


def flow_input(gray: np.ndarray) -> np.ndarray:
    """The frame as the flow sees it: area-downscaled to :data:`FLOW_LONG_SIDE`, a Gaussian of
    :data:`FLOW_DENOISE_SIGMA`, then its mean and standard deviation (+2 grey levels, so a
    uniform frame stays flat) mapped to 128 and 40, 8-bit."""
    x = cv2.GaussianBlur(downscale_long_side(gray).astype(np.float32), (0, 0), FLOW_DENOISE_SIGMA)
    mean, std = cv2.meanStdDev(x)
    return np.clip((x - float(mean[0, 0])) * (40.0 / (float(std[0, 0]) + 2.0)) + 128.0, 0, 255).astype(np.uint8)


def interval_scale(dt: float | None) -> float:
    """The factor that turns a flow over ``dt`` seconds into a flow per nominal frame interval
    (1 when ``dt`` is unknown or not positive), bounded to [1/MAX_RATE_SCALE, MAX_RATE_SCALE]."""
    if dt is None or not np.isfinite(dt) or dt <= 0:
        return 1.0
    return float(np.clip(NOMINAL_FRAME_INTERVAL_S / dt, 1.0 / MAX_RATE_SCALE, MAX_RATE_SCALE))


def farneback_flow(prev_small: np.ndarray, small: np.ndarray) -> np.ndarray:
    """(h, w, 2) float32 flow (vx, vy) from ``prev_small`` to ``small``: prev(y, x) ~ cur(y+vy, x+vx)."""
    return cv2.calcOpticalFlowFarneback(prev_small, small, None, *FARNEBACK_PARAMS)


def flow_histograms(flow: np.ndarray) -> np.ndarray:
    """The 144 motion values of a flow field (module docstring for the layout and units).

    ``flow`` is (h, w, 2) in pixels of its own grid; magnitudes are divided by max(h, w).
    Pixel (r, c) belongs to grid cell (floor(3 r / h), floor(3 c / w)).
    """
    flow = np.asarray(flow, dtype=np.float32)
    h, w = flow.shape[:2]
    if h < GRID or w < GRID:
        raise ValueError(f"flow field {w}x{h} is smaller than the {GRID}x{GRID} grid")
    vx, vy = flow[..., 0], flow[..., 1]
    mag = np.sqrt(vx * vx + vy * vy) / float(max(h, w))
    theta = np.arctan2(vy, vx)  # (-pi, pi]
    orient_bin = np.floor(theta / (2 * np.pi / N_BINS) + 0.5).astype(np.int64) % N_BINS
    mag_bin = np.searchsorted(MAGNITUDE_EDGES, mag, side="right") - 1
    np.clip(mag_bin, 0, N_BINS - 1, out=mag_bin)
    cell = ((np.arange(h) * GRID) // h)[:, None] * GRID + ((np.arange(w) * GRID) // w)[None, :]
    n_cells = GRID * GRID
    counts = np.bincount(cell.ravel(), minlength=n_cells).astype(np.float64)
    mag_hist = np.bincount((cell * N_BINS + mag_bin).ravel(), minlength=n_cells * N_BINS)
    ori_hist = np.bincount((cell * N_BINS + orient_bin).ravel(), weights=mag.ravel(),
                           minlength=n_cells * N_BINS)
    mag_hist = mag_hist.reshape(n_cells, N_BINS) / counts[:, None]
    ori_hist = ori_hist.reshape(n_cells, N_BINS) / counts[:, None]
    return np.concatenate([mag_hist, ori_hist], axis=1).ravel().astype(np.float32)


def blur_measure(gray: np.ndarray) -> float:
    """Crete-Roffet no-reference blur ("The blur effect", SPIE 2007), in [0, 1], higher = blurrier.

    Re-blur the frame with a 9-tap box filter vertically and horizontally; in each direction
    compare the absolute neighbouring-pixel differences of the frame (D_F) and of its re-blurred
    copy (D_B): V = max(0, D_F - D_B) is the variation the re-blur removed, and
    b = (sum D_F - sum V) / sum D_F. A sharp frame loses much variation (b small), an already
    blurred one little (b near 1). The result is max(b_vertical, b_horizontal). Borders are
    reflected for the filter. A frame with no variation at all (uniform) gets 1.0.
    The measure rises with blur up to a Gaussian sigma of about 5 px (motion trails of ~10-15 px),
    where it levels off: the 8-bit quantisation steps of a very smooth image count as variation.
    """
    gray = to_gray(gray)
    if min(gray.shape) < 2:
        raise ValueError(f"blur_measure needs an image of at least 2x2, got shape {gray.shape}")
    # Exact integer arithmetic: S = 9 * re-blurred frame (an unnormalised 9-tap box sum fits
    # int16), so 9 V = max(0, 9 D_F - |dS|).
    out = 0.0
    for axis in (0, 1):
        ksize = (1, BLUR_FILTER_TAPS) if axis == 0 else (BLUR_FILTER_TAPS, 1)  # (width, height)
        s = cv2.boxFilter(gray, cv2.CV_16S, ksize, normalize=False, borderType=cv2.BORDER_REFLECT)
        if axis == 0:
            f0, f1, s0, s1 = gray[:-1], gray[1:], s[:-1], s[1:]
        else:
            f0, f1, s0, s1 = gray[:, :-1], gray[:, 1:], s[:, :-1], s[:, 1:]
        d_f = cv2.absdiff(f1, f0)
        sum_f = cv2.sumElems(d_f)[0]
        if sum_f <= 0.0:
            out = max(out, 1.0)
            continue
        v9 = cv2.subtract(cv2.multiply(d_f, BLUR_FILTER_TAPS, dtype=cv2.CV_16S), cv2.absdiff(s1, s0))
        sum_v = cv2.sumElems(cv2.max(v9, 0))[0] / BLUR_FILTER_TAPS
        out = max(out, (sum_f - sum_v) / sum_f)
    return float(out)


def pruning_features(prev_gray: np.ndarray, gray: np.ndarray, dt: float | None = None) -> np.ndarray:
    """The 145-value pruning descriptor of ``gray`` given the previous frame ``prev_gray``,
    ``dt`` seconds before it (None: a nominal frame interval)."""
    prev_gray, gray = to_gray(prev_gray), to_gray(gray)
    if prev_gray.shape != gray.shape:
        raise ValueError(f"frames differ in size: {prev_gray.shape} vs {gray.shape}")
    return _features_from_small(flow_input(prev_gray), flow_input(gray), gray, dt)


def _features_from_small(prev_small, small, gray, dt: float | None = None) -> np.ndarray:
    flow = farneback_flow(prev_small, small)
    scale = interval_scale(dt)
    if scale != 1.0:
        flow *= scale
    hist = flow_histograms(flow)
    return np.concatenate([hist, np.float32([blur_measure(downscale_long_side(gray, BLUR_LONG_SIDE))])])


# ---------------------------------------------------------------- classifier
class LinearClassifier:
    """One-vs-all linear classifier: per class an L2-regularised logistic regression on
    standardised features (two classes: a single model of the second class against the first).

    The feature normalisation (mean, scale), the decision threshold, the feature definition
    (:data:`FEATURE_SPEC`) and a note of the training data travel inside the saved .npz.
    """

    def __init__(self, l2: float = 1e-2):
        self.l2 = float(l2)
        self.classes = np.zeros(0, np.int64)
        self.mean = np.zeros(0)
        self.scale = np.ones(0)
        self.weights = np.zeros((0, 0))  # (n_models, D) on standardised features
        self.bias = np.zeros(0)
        self.threshold = 0.5             # on P(UNSTABLE), used by FramePruner
        self.note = ""
        self.feature_spec = FEATURE_SPEC

    @property
    def fitted(self) -> bool:
        return self.weights.size > 0

    def fit(self, X, y, sample_weight=None) -> "LinearClassifier":
        """Fit on (N, D) features and (N,) integer labels; classes are balanced by weighting."""
        from scipy.optimize import minimize
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y).astype(np.int64)
        if X.ndim != 2 or X.shape[0] != y.shape[0] or X.shape[0] == 0:
            raise ValueError(f"bad training set: X {X.shape}, y {y.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("training features contain NaN or inf")
        self.classes = np.unique(y)
        if self.classes.size < 2:
            raise ValueError(f"need at least two classes to train, got only {self.classes.tolist()}")
        self.mean = X.mean(axis=0)
        std = X.std(axis=0)
        self.scale = np.where(std > 1e-8, std, 1.0)
        Z = (X - self.mean) / self.scale
        sw = np.ones(len(y)) if sample_weight is None else np.asarray(sample_weight, np.float64)
        targets = self.classes[1:] if self.classes.size == 2 else self.classes
        W, B = [], []
        for c in targets:
            t = np.where(y == c, 1.0, -1.0)
            # balance: each side of the one-vs-all split carries half of the total weight
            pos = t > 0
            cw = np.where(pos, 0.5 / sw[pos].sum(), 0.5 / sw[~pos].sum()) * sw

            def loss(theta, Z=Z, t=t, cw=cw):
                w, b = theta[:-1], theta[-1]
                m = t * (Z @ w + b)
                lv = np.logaddexp(0.0, -m)
                g = -cw * t * _sigmoid(-m)
                val = float(cw @ lv) + 0.5 * self.l2 * float(w @ w)
                grad = np.concatenate([Z.T @ g + self.l2 * w, [g.sum()]])
                return val, grad

            res = minimize(loss, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B",
                           options={"maxiter": 2000})
            W.append(res.x[:-1])
            B.append(res.x[-1])
        self.weights = np.array(W)
        self.bias = np.array(B)
        return self

    def _check(self, X) -> np.ndarray:
        if not self.fitted:
            raise RuntimeError("classifier is not fitted")
        X = np.asarray(X, dtype=np.float64)
        X = X[None, :] if X.ndim == 1 else X
        if X.shape[1] != self.mean.shape[0]:
            raise ValueError(f"expected {self.mean.shape[0]} features, got {X.shape[1]}")
        return X

    def decision_function(self, X) -> np.ndarray:
        """(N, n_models) logits (two classes: one column, the second class's)."""
        X = self._check(X)
        return ((X - self.mean) / self.scale) @ self.weights.T + self.bias

    def predict_proba(self, X) -> np.ndarray:
        """(N, n_classes) class probabilities, columns in the order of ``classes``."""
        s = _sigmoid(self.decision_function(X))
        if self.classes.size == 2:
            return np.concatenate([1.0 - s, s], axis=1)
        return s / np.maximum(s.sum(axis=1, keepdims=True), 1e-300)

    def predict(self, X) -> np.ndarray:
        return self.classes[np.argmax(self.predict_proba(X), axis=1)]

    def contributions(self, x, class_index: int) -> np.ndarray:
        """(D,) per-feature terms of class ``class_index``'s logit for one sample (why it scored so)."""
        z = (self._check(x)[0] - self.mean) / self.scale
        if self.classes.size == 2:
            return z * self.weights[0] * (1.0 if class_index == 1 else -1.0)
        return z * self.weights[class_index]

    # -------------------------------------------------------- persistence
    def save(self, path) -> None:
        if not self.fitted:
            raise RuntimeError("cannot save an unfitted classifier")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name("." + path.name + ".tmp.npz")
        np.savez(tmp, format_version=np.int64(MODEL_FORMAT_VERSION), kind=np.str_("ova-logistic"),
                 classes=self.classes, mean=self.mean, scale=self.scale, weights=self.weights,
                 bias=self.bias, threshold=np.float64(self.threshold), l2=np.float64(self.l2),
                 note=np.str_(self.note), feature_spec=np.str_(self.feature_spec))
        tmp.replace(path)

    @classmethod
    def load(cls, path) -> "LinearClassifier":
        path = Path(path)
        if not path.is_file():
            raise InputError(f"pruning model not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zip/npy corruption surfaces as several exception types
            raise InputError(f"cannot read pruning model {path}: {exc}") from None
        missing = {"format_version", "classes", "mean", "scale", "weights", "bias", "threshold",
                   "note", "feature_spec"} - set(data)
        if missing:
            raise InputError(f"{path} is not a pruning model (missing {', '.join(sorted(missing))})")
        version = int(data["format_version"])
        if version != MODEL_FORMAT_VERSION:
            raise InputError(f"{path}: pruning model format version {version}, this code reads "
                             f"version {MODEL_FORMAT_VERSION}; retrain with `egoreg pruning train`")
        spec = str(data["feature_spec"])
        if spec != FEATURE_SPEC:
            raise InputError(f"{path}: trained on features '{spec}', this code computes "
                             f"'{FEATURE_SPEC}'; retrain with `egoreg pruning train`")
        m = cls(l2=float(data.get("l2", 1e-2)))
        m.classes = data["classes"].astype(np.int64)
        m.mean, m.scale = data["mean"].astype(np.float64), data["scale"].astype(np.float64)
        m.weights, m.bias = data["weights"].astype(np.float64), data["bias"].astype(np.float64)
        m.threshold, m.note, m.feature_spec = float(data["threshold"]), str(data["note"]), spec
        if m.weights.ndim != 2 or m.weights.shape[1] != N_FEATURES or m.mean.shape != (N_FEATURES,):
            raise InputError(f"{path}: weights of shape {m.weights.shape} do not fit {N_FEATURES} features")
        return m


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x)))


# ---------------------------------------------------------------- the stream
def default_model_path() -> Path:
    """The shipped default weights: ``egoreg_ros/data/pruning.npz``.

    In the repository that file is a symlink to ``config/pruning.npz`` (the one copy, with
    config/PRUNING.md); installs (pip, colcon) copy its content as package data, so the
    same lookup works from a checkout, ``pip install -e`` and an installed package.
    """
    return Path(__file__).resolve().parents[1] / "data" / "pruning.npz"


@dataclass(frozen=True)
class PruneDecision:
    """keep: use the frame; score: P(unstable) (0 for frames that were not classified);
    reason: one short phrase ("first frame", "stable", "unstable: motion", "unstable: blur")."""
    keep: bool
    score: float
    reason: str


class FramePruner:
    """Keep/drop decisions over a frame stream; remembers the previous frame (pruned or not:
    the flow always describes the motion between consecutive camera frames)."""

    def __init__(self, model_path=None, threshold: float | None = None):
        self.model_path = Path(model_path) if model_path else default_model_path()
        self.model = LinearClassifier.load(self.model_path)
        if UNSTABLE not in self.model.classes:
            raise InputError(f"{self.model_path}: model has no 'unstable' class ({UNSTABLE})")
        self._unstable_col = int(np.flatnonzero(self.model.classes == UNSTABLE)[0])
        self.threshold = self.model.threshold if threshold is None else float(threshold)
        self._prev_small: np.ndarray | None = None
        self._prev_shape: tuple | None = None
        self._prev_stamp: float | None = None
        self.last_features: np.ndarray | None = None
        self.last_seconds = 0.0  # wall time of the last update (features + classifier)

    def reset(self) -> None:
        """Forget the previous frame: the next frame is treated as a first frame."""
        self._prev_small = None
        self._prev_shape = None
        self._prev_stamp = None
        self.last_features = None

    def update(self, gray: np.ndarray, stamp: float | None = None) -> PruneDecision:
        """The decision for the next frame of the stream; ``stamp`` (seconds) scales the flow to
        the nominal frame interval when the previous frame had one too."""
        t0 = time.perf_counter()
        gray = to_gray(gray)
        small = flow_input(gray)
        prev, prev_shape, prev_stamp = self._prev_small, self._prev_shape, self._prev_stamp
        self._prev_small, self._prev_shape, self._prev_stamp = small, gray.shape, stamp
        if prev is None or prev_shape != gray.shape:
            self.last_features = None
            self.last_seconds = time.perf_counter() - t0
            return PruneDecision(True, 0.0, "first frame")
        dt = None if stamp is None or prev_stamp is None else float(stamp) - float(prev_stamp)
        x = _features_from_small(prev, small, gray, dt)
        self.last_features = x
        score = float(self.model.predict_proba(x)[0, self._unstable_col])
        if score < self.threshold:
            decision = PruneDecision(True, score, "stable")
        else:
            terms = self.model.contributions(x, self._unstable_col)
            motion, blur = float(terms[:N_FLOW_FEATURES].sum()), float(terms[N_FLOW_FEATURES])
            decision = PruneDecision(False, score, "unstable: blur" if blur > motion else "unstable: motion")
        self.last_seconds = time.perf_counter() - t0
        return decision
