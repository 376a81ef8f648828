"""Segmentation metrics: confusion matrix, overall accuracy, per-class IoU, mIoU, precision/recall.

Conventions: a class absent from both truth and prediction has IoU NaN and is left out of the
mean (it says nothing about the method); a class present in either counts, even at IoU 0.
"""
from __future__ import annotations

import numpy as np

__all__ = ["confusion", "scores", "Scores"]


def confusion(truth: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """``C[i, j]``: points of true class i predicted as j (ignores truth < 0)."""
    truth = np.asarray(truth).ravel()
    pred = np.asarray(pred).ravel()
    keep = truth >= 0
    return np.bincount(truth[keep] * num_classes + pred[keep],
                       minlength=num_classes * num_classes).reshape(num_classes, num_classes)


class Scores(dict):
    """OA, IoU per class, mIoU, precision and recall per class, from a confusion matrix."""


def scores(cm: np.ndarray, names: list[str] | None = None) -> Scores:
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    support = cm.sum(axis=1)
    predicted = cm.sum(axis=0)
    union = support + predicted - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, tp / union, np.nan)
        precision = np.where(predicted > 0, tp / predicted, np.nan)
        recall = np.where(support > 0, tp / support, np.nan)
    total = cm.sum()
    names = names or [str(i) for i in range(len(cm))]
    out = Scores(
        oa=float(tp.sum() / total) if total else float("nan"),
        miou=float(np.nanmean(iou)) if np.any(~np.isnan(iou)) else float("nan"),
        iou={n: float(v) for n, v in zip(names, iou)},
        precision={n: float(v) for n, v in zip(names, precision)},
        recall={n: float(v) for n, v in zip(names, recall)},
        support={n: int(v) for n, v in zip(names, support)},
    )
    return out
