"""Depth accuracy: AbsRel, RMSE and delta < 1.25, overall and per material.

Per pixel, pooled over all frames (every pixel weighs the same), against the renderer's
depth in metres (the data set's uint16 mm). `overall` counts every pixel of the image, as the
policy sees it, background (the far clip) included; `surfaces` leaves the background out.
"""

from __future__ import annotations

import numpy as np

from services.depth.data import (BACKGROUND, BLACK_OBSTACLE, FLOOR, MATTE_OBSTACLE, MIRROR_OBSTACLE, WALL)

GROUPS = {"floor": (FLOOR,), "wall": (WALL,), "matte": (MATTE_OBSTACLE,), "black": (BLACK_OBSTACLE,),
          "mirror": (MIRROR_OBSTACLE,)}


def _stats(pred: np.ndarray, true: np.ndarray) -> dict:
    if pred.size == 0:
        return {"pixels": 0, "abs_rel": float("nan"), "rmse_m": float("nan"), "delta1": float("nan")}
    p, t = pred.astype(np.float64), true.astype(np.float64)
    ratio = np.maximum(p / t, t / p)
    return {"pixels": int(p.size), "abs_rel": float(np.mean(np.abs(p - t) / t)),
            "rmse_m": float(np.sqrt(np.mean((p - t) ** 2))), "delta1": float(np.mean(ratio < 1.25))}


def depth_metrics(pred_m: np.ndarray, true_mm: np.ndarray, material: np.ndarray) -> dict:
    """pred (N, H, W) float m, truth (N, H, W) uint16 mm, material (N, H, W) uint8 -> metrics by group."""
    true = true_mm.astype(np.float32) * np.float32(1e-3)
    out = {"overall": _stats(pred_m.ravel(), true.ravel())}
    surf = material != BACKGROUND
    out["surfaces"] = _stats(pred_m[surf], true[surf])
    for name, codes in GROUPS.items():
        m = np.isin(material, codes)
        out[name] = _stats(pred_m[m], true[m])
    return out
