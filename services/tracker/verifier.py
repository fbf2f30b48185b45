"""A second look at the cascade's whole-frame detections: a linear classifier on each box's appearance.

The oblique cascade works on grey, histogram-equalised windows of 12 x 24
pixels, and a patch of open grass can pass all its stages: on the paper
scenario it confirmed false tracks 10-17 m ahead of searching UAVs, with
detection scores (merged windows) no lower than the real target's. What the
cascade never sees is colour and the finer shape of the figure, so
:class:`BoxVerifier` looks at the box again:

* the box, widened by ``CONTEXT`` on each axis around its centre, is resampled
  to a ``PATCH`` (16 x 32 px, the upright figure's 1:2) BGR patch (edge pixels
  repeated where it leaves the image);
* features (:func:`features`): a histogram of oriented gradients of the grey
  patch (OpenCV's ``HOGDescriptor``: 4 px cells, 8 px blocks, 9 bins: 756
  values) and, on a 4 x 8 thumbnail of the patch in CIE Lab, each cell's colour
  minus the mean colour of the patch's border (the ground around the box) and
  the squares of those differences (a figure differs from the ground around
  it, in whatever colour it wears: 192 values);
* a logistic regression on the standardised features;
* optionally (a model trained with views of the fleet, ``fleet_*`` arrays in the
  file) a second logistic regression that tells the target from the fleet's own
  quadrotors: on the same features and the pairwise products of their first
  ``k`` principal components (24 in the shipped model), since a linear model
  on the features alone keeps an airframe whose rotors line up like a figure
  (measured: ``services/tracker/data/README.md``);
* a detection is kept when the first model's probability reaches ``threshold``
  and the fleet stage's reaches ``fleet_threshold`` (0.98 in the shipped model:
  the target's samples score over 0.996 there in 95 of 100 cases, an airframe
  up to 0.855 over a whole climb past a parked one, and a track's candidate is
  looked at 30 times a second, so a threshold near an airframe's scores would
  be crossed in some frame).

The model (feature means and scales, weights, bias, threshold, the patch
geometry and how it was trained) is one ``.npz`` file, trained by
``services/tracker/training/train_verifier.py`` on the project's own renders
(positives: cascade detections on the target; negatives: cascade detections
anywhere else, mined with a lower ``min_neighbors`` than the tracker uses, in
scenes of other seeds than any scenario's).

:class:`VerifiedDetector` wraps a detector: whole-frame scans (no
:class:`~services.tracker.detector.SearchWindow`: the detections that start
tracks) keep only what the verifier accepts; detections inside a confirmed
track's window are passed through, since the track's gate already vets them.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from services.tracker.detector import Box, Detection, Detector, FrameContext, SearchWindow

PATCH = (16, 32)  # (width, height) [px] of the resampled patch
CONTEXT = 1.5  # patch side / box side, on each axis
THUMB = (4, 8)  # (width, height) [cells] of the colour thumbnail
_HOG = dict(winSize=PATCH, blockSize=(8, 8), blockStride=(4, 4), cellSize=(4, 4), nbins=9)


def patch(image_bgr: np.ndarray, box_px: Box, size: tuple[int, int] = PATCH, context: float = CONTEXT
          ) -> np.ndarray:
    """(H, W, 3) uint8 BGR patch of ``box_px`` (x, y, w, h) [px] widened ``context`` times about its
    centre, resampled (bilinear) to ``size`` (W, H); pixels beyond the image repeat its edge."""
    x, y, w, h = (float(c) for c in box_px)
    if not (w > 0.0 and h > 0.0):
        raise ValueError(f"box_px={box_px!r}: width and height must be positive [px]")
    pw, ph = context * w, context * h
    sx, sy = size[0] / pw, size[1] / ph
    x0, y0 = x + w / 2.0 - pw / 2.0, y + h / 2.0 - ph / 2.0
    m = np.array([[sx, 0.0, -x0 * sx + 0.5 * sx - 0.5], [0.0, sy, -y0 * sy + 0.5 * sy - 0.5]])
    return cv2.warpAffine(image_bgr, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


_hog = None


def features(p: np.ndarray) -> np.ndarray:
    """(948,) float32 features of one ``PATCH`` BGR patch (see the module notes)."""
    global _hog
    if _hog is None:
        _hog = cv2.HOGDescriptor(_HOG["winSize"], _HOG["blockSize"], _HOG["blockStride"], _HOG["cellSize"],
                                 _HOG["nbins"])
    grey = cv2.cvtColor(p, cv2.COLOR_BGR2GRAY)
    hog = _hog.compute(grey).reshape(-1)
    lab = cv2.cvtColor(p, cv2.COLOR_BGR2LAB).astype(np.float32) / 255.0
    border = np.concatenate([lab[0], lab[-1], lab[1:-1, 0], lab[1:-1, -1]])
    diff = cv2.resize(lab, THUMB, interpolation=cv2.INTER_AREA).reshape(-1, 3) - border.mean(axis=0)
    return np.concatenate([hog, diff.reshape(-1), (diff ** 2).reshape(-1)]).astype(np.float32)


def quadratic_terms(f: np.ndarray, mean: np.ndarray, scale: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """(n, d + k(k+1)/2) features ``f`` (n, d) followed by the pairwise products (upper triangle,
    squares included) of their projections on the ``basis`` (d, k) after standardising."""
    z = ((f - mean) / scale) @ basis
    iu = np.triu_indices(basis.shape[1])
    return np.concatenate([f, (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]], axis=1)


FLEET_KEYS = ("fleet_mean", "fleet_scale", "fleet_basis", "fleet_ex_mean", "fleet_ex_scale", "fleet_weights",
              "fleet_bias", "fleet_threshold")


class BoxVerifier:
    """The trained classifier of a ``.npz`` model file (see the module notes)."""

    def __init__(self, path: str | Path, threshold: float | None = None):
        """``threshold``: the probability a box needs (None: the model's own)."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"verifier={str(path)!r}: model file does not exist")
        try:
            with np.load(p, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise ValueError(f"verifier={str(path)!r}: not a verifier model (.npz): {exc}") from exc
        need = ("mean", "scale", "weights", "bias", "threshold", "patch", "context")
        missing = [k for k in need if k not in d]
        if missing:
            raise ValueError(f"verifier={str(path)!r}: model file lacks {missing}")
        n = d["weights"].shape[0]
        if d["mean"].shape != (n,) or d["scale"].shape != (n,) or not (d["scale"] > 0).all():
            raise ValueError(f"verifier={str(path)!r}: mean, scale and weights must be ({n},), scale > 0")
        if tuple(int(v) for v in d["patch"]) != PATCH or float(d["context"]) != CONTEXT:
            raise ValueError(f"verifier={str(path)!r}: trained on {tuple(d['patch'])} patches at context "
                             f"{float(d['context'])}, this code makes {PATCH} at {CONTEXT}")
        probe = features(np.zeros((PATCH[1], PATCH[0], 3), np.uint8))
        if probe.shape != (n,):
            raise ValueError(f"verifier={str(path)!r}: {n} weights, the features have {probe.shape[0]}")
        self.path = p
        self.mean = d["mean"].astype(np.float64)
        self.scale = d["scale"].astype(np.float64)
        self.weights = d["weights"].astype(np.float64)
        self.bias = float(d["bias"])
        self.threshold = float(d["threshold"]) if threshold is None else float(threshold)
        have = [k for k in FLEET_KEYS if k in d]
        self.fleet = None
        if have:
            if len(have) != len(FLEET_KEYS):
                raise ValueError(f"verifier={str(path)!r}: fleet stage lacks {sorted(set(FLEET_KEYS) - set(have))}")
            f = {k[len("fleet_"):]: d[k].astype(np.float64) for k in FLEET_KEYS}
            k = f["basis"].shape[1] if f["basis"].ndim == 2 else -1
            m = n + k * (k + 1) // 2
            if (f["mean"].shape != (n,) or f["scale"].shape != (n,) or f["basis"].shape != (n, k)
                    or f["ex_mean"].shape != (m,) or f["ex_scale"].shape != (m,) or f["weights"].shape != (m,)
                    or not (f["scale"] > 0).all() or not (f["ex_scale"] > 0).all()):
                raise ValueError(f"verifier={str(path)!r}: fleet stage arrays do not fit {n} features")
            f["bias"] = float(f["bias"])
            f["threshold"] = float(f["threshold"])
            if not 0.0 < f["threshold"] < 1.0:
                raise ValueError(f"verifier={str(path)!r}: fleet_threshold={f['threshold']!r} must be in (0, 1)")
            self.fleet = f

    def probabilities(self, image_bgr: np.ndarray, boxes_px) -> np.ndarray:
        """(k,) probability [0..1] that each box (x, y, w, h) [px] of ``image_bgr`` holds the target."""
        boxes = list(boxes_px)
        if not boxes:
            return np.empty(0)
        img = np.asarray(image_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image_bgr must be (H, W, 3) uint8 BGR, got shape {img.shape} dtype {img.dtype}")
        return self.feature_probabilities(np.stack([features(patch(img, b)) for b in boxes]))

    def feature_probabilities(self, f: np.ndarray) -> np.ndarray:
        """(n,) probability for each row of :func:`features` values ``f`` (n, d): the target model's,
        and 0 where the model has a fleet stage and it scores the box under ``fleet_threshold``."""
        f = np.asarray(f, dtype=np.float64)
        p = self.target_probabilities(f)
        if self.fleet is not None:
            p = np.where(self.fleet_probabilities(f) >= self.fleet["threshold"], p, 0.0)
        return p

    def target_probabilities(self, f: np.ndarray) -> np.ndarray:
        """(n,) the first model's probability for each row of ``f`` (the fleet stage left out)."""
        f = np.asarray(f, dtype=np.float64)
        return _logistic(((f - self.mean) / self.scale) @ self.weights + self.bias)

    def fleet_probabilities(self, f: np.ndarray) -> np.ndarray:
        """(n,) the fleet stage's probability that each row of ``f`` is the target, not a UAV of the
        fleet (ones without a fleet stage)."""
        f = np.asarray(f, dtype=np.float64)
        if self.fleet is None:
            return np.ones(len(f))
        q = self.fleet
        x = quadratic_terms(f, q["mean"], q["scale"], q["basis"])
        return _logistic(((x - q["ex_mean"]) / q["ex_scale"]) @ q["weights"] + q["bias"])

    def accept(self, image_bgr: np.ndarray, boxes_px) -> np.ndarray:
        """(k,) bool: the boxes whose probability reaches ``threshold``."""
        return self.probabilities(image_bgr, boxes_px) >= self.threshold


def _logistic(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(z, -60.0, 60.0)))


class VerifiedDetector(Detector):
    """``base``'s detections, those of whole-frame scans filtered by ``verifier`` (module notes)."""

    def __init__(self, base: Detector, verifier: BoxVerifier):
        self.base = base
        self.verifier = verifier
        self.verify_cpu_s = 0.0  # thread CPU spent in the second stage [s] (for benchmarks; never read back)

    def detect(self, image_bgr: np.ndarray, ctx: FrameContext, window: SearchWindow | None = None
               ) -> list[Detection]:
        img = np.asarray(image_bgr)
        if img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"image_bgr must be a colour (H, W, 3|4) image for the verifier, got shape {img.shape}")
        dets = self.base.detect(img, ctx, window)
        if window is not None or not dets:
            return dets
        t0 = time.thread_time()
        keep = self.verifier.accept(img, [d.box_px for d in dets])
        self.verify_cpu_s += time.thread_time() - t0
        return [d for d, k in zip(dets, keep) if k]
