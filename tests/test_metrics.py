import json

import numpy as np
import pytest

from featdet.metrics import confusion, score, truth_from_cloud, truth_from_colors
from featdet.cloud import PointCloud


def test_scores_by_hand():
    pred = np.array([1, 1, 1, 0, 0, 0, 0, 1], bool)
    truth = np.array([1, 1, 0, 1, 0, 0, 0, 0], bool)
    s = score(pred, truth)
    assert (s["tp"], s["fp"], s["tn"], s["fn"]) == (2, 2, 3, 1)
    assert s["precision"] == pytest.approx(0.5)
    assert s["recall"] == pytest.approx(2 / 3)
    assert s["iou"] == pytest.approx(2 / 5)  # TP/(TP+FP+FN), not the paper's typo
    assert s["f1"] == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    assert s["mcc"] == pytest.approx((2 * 3 - 2 * 1) / np.sqrt(4 * 3 * 5 * 4))


def test_empty_denominators_are_zero():
    s = score(np.zeros(4, bool), np.zeros(4, bool))
    assert s["precision"] == s["recall"] == s["f1"] == s["iou"] == s["mcc"] == 0.0
    with pytest.raises(ValueError):
        confusion(np.zeros(3, bool), np.zeros(4, bool))


def test_truth_from_cloud():
    cloud = PointCloud.from_arrays(
        np.zeros((3, 3)),
        red=np.array([255, 168, 255], np.uint8),
        green=np.array([255, 0, 196], np.uint8),
        blue=np.array([255, 0, 93], np.uint8),
        label=np.array([0, 1, 2]),
    )
    assert truth_from_cloud(cloud, "color").tolist() == [False, True, True]
    assert truth_from_cloud(cloud, "label").tolist() == [False, True, True]
    with pytest.raises(ValueError, match="'nope' is not in the cloud"):
        truth_from_cloud(cloud, "nope")


def test_published_pcednet_scores_reproduce_exactly(pcednet_dir):
    plyfile = pytest.importorskip("plyfile")
    default = pcednet_dir / "default"
    names = json.loads((default / "nameToId.json").read_text())
    rows = [l.split() for l in (default / "pced-scores.txt").read_text().splitlines() if l and not l.startswith("#")]
    for name, idx in names.items():
        gt = plyfile.PlyData.read(str(default / "GT" / name))["vertex"].data
        pred = plyfile.PlyData.read(str(default / "pced" / name))["vertex"].data
        truth = truth_from_colors(gt["red"], gt["green"], gt["blue"])
        detected = truth_from_colors(pred["red"], pred["green"], pred["blue"])
        s = score(detected, truth)
        pre, rec, mcc, tp, fp, tn, fn = rows[idx]
        assert (s["tp"], s["fp"], s["tn"], s["fn"]) == (int(tp), int(fp), int(tn), int(fn)), name
        assert s["precision"] == pytest.approx(float(pre), abs=1e-6)
        assert s["recall"] == pytest.approx(float(rec), abs=1e-6)
        assert s["mcc"] == pytest.approx(float(mcc), abs=1e-6)
