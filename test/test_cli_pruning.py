"""``egoreg pruning train / eval / make-training-data`` on sequences the test renders."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.cli import main
from egoreg_ros.frontend.pruning import LinearClassifier
from egoreg_ros.io.labels import FrameLabel, find_sequences, read_labels_csv, write_labels_csv

from _synthetic import yaw_frames

RATES = [0.0] * 5 + [250.0] * 5 + [0.0] * 4 + [-220.0] * 4


def write_sequence(folder, seed, night=True):
    """A labelled sequence: still, fast turn, still, fast turn (unstable = turning)."""
    (folder / "images").mkdir(parents=True)
    if night:
        (folder / "images_night").mkdir()
    labels = []
    for i, (frame, speed, blur) in enumerate(yaw_frames(seed, RATES)):
        name = f"{i:04d}.png"
        cv2.imwrite(str(folder / "images" / name), frame)
        if night:
            cv2.imwrite(str(folder / "images_night" / name), (frame * 0.3).astype(np.uint8))
        labels.append(FrameLabel(name, int(speed >= 60), speed, blur))
    write_labels_csv(folder / "labels.csv", labels)
    return labels


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
    root = tmp_path_factory.mktemp("seqs")
    write_sequence(root / "train" / "a", 70)
    write_sequence(root / "test" / "b", 71, night=False)
    return root


def test_train_then_eval(sequences, tmp_path, capsys):
    model = tmp_path / "m.npz"
    assert main(["pruning", "train", "--sequences", str(sequences / "train"), "--out", str(model)]) == 0
    out = capsys.readouterr().out
    assert "2 sequences" in out and model.is_file()                     # day + night
    m = LinearClassifier.load(model)
    assert "a (17 frames" in m.note and "a/night" in m.note and "egoreg pruning train" in m.note
    csv_path = tmp_path / "decisions.csv"
    assert main(["pruning", "eval", "--sequences", str(sequences / "test" / "b"), "--model", str(model),
                 "--csv", str(csv_path)]) == 0
    out = capsys.readouterr().out
    line = next(l for l in out.splitlines() if l.startswith("b:"))
    # 9 turning frames of 17 scored (the first frame is not); the ones at the turns' edges
    # are the hard ones, the model must get most of them
    prec = float(line.split("precision ")[1].split()[0])
    rec = float(line.split("recall ")[1].split()[0])
    assert prec >= 0.75 and rec >= 0.75, line
    assert "time/frame median" in out
    rows = csv_path.read_text().splitlines()
    assert rows[0] == "sequence,name,keep,score,reason,unstable" and len(rows) == 1 + len(RATES)


def test_eval_without_labels_reports_what_it_keeps(sequences, tmp_path, capsys):
    model = tmp_path / "m.npz"
    main(["pruning", "train", "--sequences", str(sequences / "train"), "--out", str(model), "--images", "day"])
    unl = tmp_path / "unlabelled"
    shutil.copytree(sequences / "test" / "b" / "images", unl / "images")
    capsys.readouterr()
    assert main(["pruning", "eval", "--sequences", str(unl), "--model", str(model)]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith("unlabelled:"))
    assert f"{len(RATES)} frames, kept" in line and "pruned" in line and "precision" not in line
    # the frames in the middle of the fast turns are among the pruned ones
    assert "0007.png" in line and "0016.png" in line


@pytest.mark.parametrize("argv, message", [
    (["pruning", "eval", "--sequences", "/nonexistent/seq"], "sequence folder not found"),
    (["pruning", "train", "--sequences", "EMPTY", "--out", "x.npz"], "neither a sequence folder"),
    (["pruning", "train", "--sequences", "NOLABELS", "--out", "x.npz"], "no labels.csv"),
    (["pruning", "eval", "--sequences", "NOIMAGES"], "no images in"),
    (["pruning", "eval", "--sequences", "NOLABELS", "--model", "missing.npz"], "pruning model not found"),
    (["pruning", "eval", "--sequences", "NOLABELS", "--images", "night"], "no images_night/"),
])
def test_clear_errors(tmp_path, capsys, argv, message):
    (tmp_path / "EMPTY").mkdir()
    (tmp_path / "NOLABELS" / "images").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "NOLABELS" / "images" / "0.png"), np.zeros((40, 40), np.uint8))
    (tmp_path / "NOIMAGES" / "images").mkdir(parents=True)
    argv = [str(tmp_path / a) if a in ("EMPTY", "NOLABELS", "NOIMAGES", "missing.npz") else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_labels_must_cover_the_images(sequences, tmp_path):
    seq = tmp_path / "s"
    shutil.copytree(sequences / "test" / "b", seq)
    lines = (seq / "labels.csv").read_text().splitlines()
    (seq / "labels.csv").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(Exception, match="no label for 1 image"):
        find_sequences([seq], require_labels=True)


def test_make_training_data_layout_and_determinism(tmp_path, capsys):
    argv = ["pruning", "make-training-data", "--seeds", "5", "--frames", "4", "--size", "96x72"]
    assert main(argv + ["--out", str(tmp_path / "a")]) == 0
    assert main(argv + ["--out", str(tmp_path / "b"), "--no-night"]) == 0
    seq = tmp_path / "a" / "sequences" / "pr-seed5"
    labels = read_labels_csv(seq / "labels.csv")
    assert sorted(labels) == [f"{i:06d}.jpg" for i in range(4)]
    assert len(list((seq / "images_night").iterdir())) == 4
    cams = read_cameras_csv(seq / "cameras.csv")
    assert cams["000000.jpg"].width == 96 and cams["000000.jpg"].fx == pytest.approx(450 * 96 / 640)
    other = tmp_path / "b" / "sequences" / "pr-seed5"
    assert (other / "labels.csv").read_text() == (seq / "labels.csv").read_text()
    assert (other / "images" / "000003.jpg").read_bytes() == (seq / "images" / "000003.jpg").read_bytes()
    assert not (other / "images_night").exists()
    # the layout is what train/eval read
    assert [s.name for s in find_sequences([tmp_path / "a"])] == ["pr-seed5", "pr-seed5/night"]
