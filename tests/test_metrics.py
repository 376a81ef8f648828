"""Metrics match scikit-learn on hand-made cases, empty classes included."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, confusion_matrix, jaccard_score, precision_score, recall_score

from tunnelclean.metrics import confusion, scores


@pytest.mark.parametrize("case", ["random", "perfect", "empty_class", "absent_everywhere"])
def test_against_sklearn(case, rng):
    k = 4
    if case == "random":
        t, p = rng.integers(0, k, 500), rng.integers(0, k, 500)
    elif case == "perfect":
        t = rng.integers(0, k, 300)
        p = t.copy()
    elif case == "empty_class":          # class 3 predicted but never true
        t, p = rng.integers(0, 3, 400), rng.integers(0, k, 400)
    else:                                # class 3 neither true nor predicted
        t, p = rng.integers(0, 3, 400), rng.integers(0, 3, 400)
    cm = confusion(t, p, k)
    assert np.array_equal(cm, confusion_matrix(t, p, labels=range(k)))
    s = scores(cm)
    assert s["oa"] == pytest.approx(accuracy_score(t, p))
    present = [c for c in range(k) if (t == c).any() or (p == c).any()]
    ref = jaccard_score(t, p, labels=present, average=None, zero_division=0)
    for c, v in zip(present, ref):
        assert s["iou"][str(c)] == pytest.approx(v)
    assert s["miou"] == pytest.approx(np.mean(ref))
    if case == "absent_everywhere":
        assert np.isnan(s["iou"]["3"])
    if case == "empty_class":
        assert s["iou"]["3"] == 0.0 and np.isnan(s["recall"]["3"])
    for c in present:
        if (p == c).any():
            assert s["precision"][str(c)] == pytest.approx(
                precision_score(t, p, labels=[c], average=None, zero_division=0)[0])
        if (t == c).any():
            assert s["recall"][str(c)] == pytest.approx(
                recall_score(t, p, labels=[c], average=None, zero_division=0)[0])


def test_ignored_truth_and_hand_example():
    t = np.array([0, 0, 1, 1, -1])
    p = np.array([0, 1, 1, 1, 0])
    cm = confusion(t, p, 2)
    assert cm.tolist() == [[1, 1], [0, 2]]
    s = scores(cm, ["lining", "other"])
    assert s["oa"] == 0.75
    assert s["iou"] == {"lining": 0.5, "other": 2 / 3}
    assert s["miou"] == pytest.approx((0.5 + 2 / 3) / 2)
