"""Night variants of labelled sequences (egoreg_ros.synth.night_variants, `egoreg pruning make-variants`)."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from egoreg_ros.io.files import InputError
from egoreg_ros.io.labels import FrameLabel, find_sequences, read_labels_csv, write_labels_csv
from egoreg_ros.synth.night_variants import VariantRenderer, parse_variant, write_variant
from egoreg_ros.synth.street import procedural_texture


@pytest.fixture
def sequence(tmp_path):
    d = tmp_path / "seq"
    (d / "images").mkdir(parents=True)
    tex = procedural_texture(140, 200, np.random.default_rng(1))
    labels = []
    for i in range(9):
        n = f"{i:06d}.png"
        cv2.imwrite(str(d / "images" / n), tex[10:130, i:160 + i])
        labels.append(FrameLabel(n, int(i == 4), 10.0 * i, 0.5 * i))
    write_labels_csv(d / "labels.csv", labels)
    return d


def test_parse_variant():
    v = parse_variant("dark+noisy+rate3")
    assert v.steps == ("dark", "noisy") and v.step == 3
    assert parse_variant("rate2+rate3").step == 6
    with pytest.raises(InputError, match="unknown variant step"):
        parse_variant("dark+sepia")


def test_photometric_steps():
    img = np.full((40, 50), 200, np.uint8)
    assert VariantRenderer(parse_variant("dark")).apply(img).mean() == pytest.approx(50, abs=0.5)
    assert VariantRenderer(parse_variant("gamma")).apply(img).mean() == pytest.approx(255 * (200 / 255) ** 2.2, abs=0.5)
    noisy = VariantRenderer(parse_variant("noisy"), seed=3).apply(img).astype(float)
    assert noisy.std() == pytest.approx(np.sqrt(0.5 * 200 + 16), rel=0.1)
    again = VariantRenderer(parse_variant("noisy"), seed=3).apply(img)
    np.testing.assert_array_equal(noisy.astype(np.uint8), again)      # deterministic for a seed
    glare = VariantRenderer(parse_variant("glare"), seed=1).apply(np.zeros((120, 160), np.uint8))
    assert glare.max() >= 150 and glare.mean() < 60


def test_write_variant_keeps_labels_and_divides_the_frame_rate(sequence, tmp_path):
    seq = find_sequences([sequence])[0]
    assert seq.fps == 30.0
    n = write_variant(seq, tmp_path / "v", "dark+rate2", seed=0)
    assert n == 5
    out = find_sequences([tmp_path / "v"], require_labels=True)[0]
    assert out.names == seq.names[::2] and out.fps == 15.0
    assert {k: v.unstable for k, v in read_labels_csv(tmp_path / "v" / "labels.csv").items()} == \
        {k: seq.labels[k].unstable for k in seq.names[::2]}
    info = json.loads((tmp_path / "v" / "sequence.json").read_text())
    assert info["variant"] == "dark+rate2" and info["fps"] == 15.0
    src = cv2.imread(str(sequence / "images" / seq.names[2]), 0).astype(float)
    dst = cv2.imread(str(tmp_path / "v" / "images" / seq.names[2]), 0).astype(float)
    assert np.abs(dst - src * 0.25).max() <= 0.5 + 1e-9


def test_make_variants_cli(sequence, tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "egoreg_ros", "pruning", "make-variants", "--sequences", str(sequence),
                        "--out", str(out), "--variants", "gamma+noisy", "rate3"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["seq-gamma+noisy", "seq-rate3"]
    assert find_sequences([out / "seq-rate3"])[0].fps == 10.0
    r = subprocess.run([sys.executable, "-m", "egoreg_ros", "pruning", "make-variants", "--sequences", str(sequence),
                        "--out", str(out), "--variants", "fog"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown variant step 'fog'" in r.stderr


def test_drop_keeps_the_frame_rate(sequence, tmp_path):
    """drop2: every second frame, the stream's rate unknown to its consumer (fps kept)."""
    seq = find_sequences([sequence])[0]
    assert write_variant(seq, tmp_path / "d", "drop2") == 5
    out = find_sequences([tmp_path / "d"])[0]
    assert out.names == seq.names[::2] and out.fps == 30.0
    assert parse_variant("noisy+drop3+rate2").step == 6 and parse_variant("noisy+drop3+rate2").fps_step == 2


def test_pruning_eval_rejects_a_bad_frame_rate(sequence):
    r = subprocess.run([sys.executable, "-m", "egoreg_ros", "pruning", "eval", "--sequences", str(sequence),
                        "--fps", "-3"], capture_output=True, text=True)
    assert r.returncode == 2 and "--fps must be positive" in r.stderr and "Traceback" not in r.stderr
