"""The learned target detector: a small fully convolutional network (ONNX) run by OpenCV's ``cv2.dnn``.

The network (``services/tracker/training/train_learned.py``; recipe and figures
in ``services/tracker/data/README.md``) takes the BGR camera image at its own
resolution and gives, on a grid of 8 x 8 px cells, a centre heatmap per class
(0 pedestrian, 1 vehicle), the centre's offset in its cell and the box's log
size: a *proposal* is a local maximum (3 x 3 cells) of the target class's
heatmap, its box ``(x, y, w, h)`` [px] in OpenCV's image frame
(:mod:`services.tracker.detector`). Without a second stage a detection is a
proposal at or above ``threshold``, its score the heatmap value (a
probability, 0..1). With one (``train_second_stage.py``), each proposal at or
above ``proposal_threshold`` is looked at again at full resolution (a
:func:`patch` around it, classified background / pedestrian / vehicle), and a
detection is one whose probability of the target's class reaches
``threshold``, its score that probability; a second stage that also
regresses the box (7 outputs) moves and resizes it (:func:`refine`), and of
two refined detections that overlap (:data:`NMS_IOU`) the weaker is dropped.

Contracts:

* a whole-frame scan needs no camera pose: ``ctx`` may be None;
* with a :class:`SearchWindow` only the window (plus 64 px of context, on the
  whole frame's grid of 32 px blocks) is run through the network, and only detections centred
  in the window whose size is within ``window_size_ratio`` of the expected
  box's are kept;
* :meth:`LearnedDetector.scan` returns the raw detections (the proposals,
  before any second stage and the window's position and size gate) beside the
  kept ones;
* single-threaded (``cv2.setNumThreads(threads)`` at construction; OpenCV's
  setting is process-wide) and deterministic: the same image gives the same
  boxes (rounded to 1/1000 px, scores to 1e-6) on every run.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from shared.camera import Camera
from services.tracker.detector import Detection, Detector, FrameContext, SearchWindow, TargetExtent
from services.tracker.metrics import iou

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODEL = ROOT / "services" / "tracker" / "data" / "learned_detector.onnx"
CLASSES = ("pedestrian", "vehicle")
STRIDE = 8  # px per heatmap cell
BLOCK = 32  # the network's input sides must be multiples of this [px]
WINDOW_CONTEXT_PX = 64  # context around a search window given to the network [px]
PATCH = 32  # side of the second stage's input patch [px]
MAX_PROPOSALS = 16  # heatmap peaks per image the second stage looks at, strongest first
PATCH_SIDE_PX = (16.0, 192.0)  # least and greatest side of the image square a patch is cut from [px]
NMS_IOU = 0.4  # of two refined second-stage detections overlapping this much, the weaker is dropped
DELTA_CLIP = (-1.0, 1.0, -2.0, 2.0)  # bounds of a refinement's centre shift [patch sides] and log size change


def patch_side(box_px) -> float:
    """Side [px] of the image square the second stage looks at for a proposed box: twice the box's
    longer side, within :data:`PATCH_SIDE_PX`."""
    return float(np.clip(2.0 * max(box_px[2], box_px[3]), *PATCH_SIDE_PX))


def patch(image_bgr: np.ndarray, box_px) -> np.ndarray:
    """The second stage's input for ``box_px`` (x, y, w, h) [px]: the square of :func:`patch_side`
    centred on the box, resampled (bilinear, edges replicated) to PATCH x PATCH, BGR uint8."""
    x, y, w, h = box_px
    side = patch_side(box_px)
    k = PATCH / side
    cx, cy = x + w / 2.0, y + h / 2.0
    m = np.array([[k, 0.0, PATCH / 2.0 - k * cx], [0.0, k, PATCH / 2.0 - k * cy]])
    return cv2.warpAffine(image_bgr, m, (PATCH, PATCH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def box_deltas(box_px, true_px) -> tuple[float, float, float, float]:
    """The second stage's regression target for a proposed box ``box_px`` and the true box ``true_px``
    (both (x, y, w, h) [px]): the centre's shift in units of the patch's side (:func:`patch_side` of
    ``box_px``), x then y, and the log of the true width and height over the proposed ones (zeros:
    the proposal as it is)."""
    side = patch_side(box_px)
    x, y, w, h = box_px
    tx, ty, tw, th = true_px
    return ((tx + tw / 2 - x - w / 2) / side, (ty + th / 2 - y - h / 2) / side,
            math.log(max(tw, 0.5) / max(w, 0.5)), math.log(max(th, 0.5) / max(h, 0.5)))


def refine(box_px, deltas) -> tuple[float, float, float, float]:
    """The box (x, y, w, h) [px] that :func:`box_deltas` ``deltas`` (clipped to :data:`DELTA_CLIP`)
    make of the proposed ``box_px``."""
    side = patch_side(box_px)
    x, y, w, h = box_px
    lo = DELTA_CLIP
    dx, dy = (float(np.clip(v, lo[0], lo[1])) for v in deltas[:2])
    dw, dh = (float(np.clip(v, lo[2], lo[3])) for v in deltas[2:4])
    cx, cy = x + w / 2 + dx * side, y + h / 2 + dy * side
    bw, bh = math.exp(dw) * max(w, 0.5), math.exp(dh) * max(h, 0.5)
    return cx - bw / 2, cy - bh / 2, bw, bh


@dataclass(frozen=True)
class Scan:
    """One image's detections: ``kept`` (the result of :meth:`LearnedDetector.detect`) and ``raw``
    (every heatmap peak at or above the threshold, before any position or size gate)."""

    kept: list[Detection]
    raw: list[Detection]


def model_meta(model_path: str | Path) -> dict:
    """The JSON beside the model (same stem, ``.json``): its threshold and how it was trained; {} if none."""
    p = Path(model_path).with_suffix(".json")
    return json.loads(p.read_text()) if p.is_file() else {}


class LearnedDetector(Detector):
    """The learned detector (module notes) for one target ``kind`` ('pedestrian' or 'vehicle').

    ``camera``: the camera model whose images are scanned (their size must be
    ``camera.width_px`` x ``camera.height_px``); ``extent``: the target's size [m] (the
    expected box of a search window comes from it via the tracker); ``threshold``: the heatmap
    value a detection needs (None: the model's own for ``kind``, from the JSON beside it, else 0.5);
    ``window_size_ratio`` (low, high): the sizes (square root of the box area relative to the
    window's expected box) a detection inside a search window may have; ``max_detections``:
    at most this many per image, best first.

    ``second_stage``: the patch classifier (ONNX, ``train_second_stage.py``) that looks again at
    each heatmap peak at or above ``proposal_threshold`` (a :func:`patch` of it); a detection's
    score is then the classifier's probability of ``kind``, and ``threshold`` applies to it. A
    second stage whose output has 7 columns (probabilities, then :func:`box_deltas`) also refines
    each box (:func:`refine`); of refined detections overlapping at IoU >= :data:`NMS_IOU` only the
    stronger is kept.
    "auto" (the default): the one the model's JSON names (``second_stage``, beside the model: a file,
    or a file per class), if any, with its ``proposal_threshold``; None: none (the heatmap value is
    the score).
    """

    def __init__(self, camera: Camera = Camera(), extent: TargetExtent = TargetExtent(),
                 threshold: float | None = None, *, kind: str = "pedestrian",
                 model_path: str | Path = DEFAULT_MODEL, window_size_ratio: tuple[float, float] = (0.4, 2.5),
                 max_detections: int = 10, threads: int = 1, second_stage: str | Path | None = "auto",
                 proposal_threshold: float | None = None):
        path = Path(model_path)
        if not path.is_file():
            raise FileNotFoundError(f"model_path={str(model_path)!r}: no such model file")
        kind = getattr(kind, "value", kind)
        if kind not in CLASSES:
            raise ValueError(f"kind={kind!r} must be one of {CLASSES}")
        meta = model_meta(path)
        named = meta.get("second_stage")  # one file for both classes, or {class: file}
        if isinstance(named, dict):
            named = named.get(kind)
        shipped = path.parent / named if named else None
        if second_stage == "auto":
            second_stage = shipped
        if threshold is None:  # the JSON's thresholds hold for the pair it names
            same = (None if second_stage is None else Path(second_stage)) == shipped
            threshold = float(meta.get("thresholds", {}).get(kind, 0.5)) if same else 0.5
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"threshold={threshold!r} must be in (0, 1)")
        if proposal_threshold is None:
            proposal_threshold = float(meta.get("proposal_threshold", 0.15)) if second_stage is not None else threshold
        if not 0.0 < proposal_threshold < 1.0:
            raise ValueError(f"proposal_threshold={proposal_threshold!r} must be in (0, 1)")
        lo, hi = (float(v) for v in window_size_ratio)
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"window_size_ratio={window_size_ratio!r} must be (low, high), 0 < low <= 1 <= high")
        if int(max_detections) != max_detections or max_detections < 1:
            raise ValueError(f"max_detections={max_detections!r} must be a positive integer")
        if not isinstance(camera, Camera):
            raise TypeError(f"camera={camera!r} must be a shared.camera.Camera")
        if not isinstance(extent, TargetExtent):
            raise TypeError(f"extent={extent!r} must be a TargetExtent")
        cv2.setNumThreads(int(threads))
        try:
            self._net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise ValueError(f"model_path={str(model_path)!r}: OpenCV could not load the network: {exc}") from exc
        self._net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        self._net.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
        self._second = None
        if second_stage is not None:
            sp = Path(second_stage)
            if not sp.is_file():
                raise FileNotFoundError(f"second_stage={str(second_stage)!r}: no such model file")
            try:
                self._second = cv2.dnn.readNetFromONNX(str(sp))
            except cv2.error as exc:
                raise ValueError(f"second_stage={str(second_stage)!r}: OpenCV could not load the network: "
                                 f"{exc}") from exc
            self._second.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
            self._second.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
        self.second_stage = None if second_stage is None else Path(second_stage)
        self.proposal_threshold = float(proposal_threshold)
        self.verify_cpu_s = 0.0  # thread CPU spent in the second stage [s] (for benchmarks; never read back)
        self.model_path = path
        self.camera = camera
        self.extent = extent
        self.kind = kind
        self.class_index = CLASSES.index(kind)
        self.threshold = float(threshold)
        self.window_size_ratio = (lo, hi)
        self.max_detections = int(max_detections)
        self.last_scan: Scan | None = None

    # ----- the network -----
    def _maps(self, bgr: np.ndarray) -> np.ndarray:
        """(6, H/8, W/8) float32 maps of a BGR image whose sides are multiples of 32 px."""
        blob = np.ascontiguousarray(bgr.transpose(2, 0, 1), dtype=np.float32)[None]
        self._net.setInput(blob)
        return self._net.forward()[0]

    def _peaks(self, maps: np.ndarray, ox: float, oy: float, threshold: float, limit: int) -> list[Detection]:
        logit = maps[self.class_index]
        floor = math.log(threshold / (1.0 - threshold))  # sigmoid(logit) >= threshold
        peak = (logit >= floor) & (logit >= cv2.dilate(logit, np.ones((3, 3), np.uint8)))
        rows, cols = np.nonzero(peak)
        if not len(rows):
            return []
        nc = len(CLASSES)
        lg = logit[rows, cols].astype(np.float64)
        score = 1.0 / (1.0 + np.exp(-lg))
        cx = (cols + maps[nc, rows, cols]) * STRIDE + ox
        cy = (rows + maps[nc + 1, rows, cols]) * STRIDE + oy
        w = np.exp(np.clip(maps[nc + 2, rows, cols], -3.0, 5.0)) * STRIDE
        h = np.exp(np.clip(maps[nc + 3, rows, cols], -3.0, 5.0)) * STRIDE
        out = [Detection((round(float(a - bw / 2), 3), round(float(b - bh / 2), 3), round(float(bw), 3),
                          round(float(bh), 3)), round(float(s), 6))
               for a, b, bw, bh, s in zip(cx, cy, w, h, score)]
        out.sort(key=lambda d: (-d.score, d.box_px))
        return out[:limit]

    def _rescore(self, image: np.ndarray, proposals: list[Detection]) -> list[Detection]:
        """The proposals the second stage gives ``threshold`` or more, scored by it, best first."""
        if not proposals:
            return []
        t0 = time.thread_time()
        blob = np.stack([patch(image, d.box_px) for d in proposals]).transpose(0, 3, 1, 2).astype(np.float32)
        self._second.setInput(np.ascontiguousarray(blob))
        res = self._second.forward()
        prob = res[:, 1 + self.class_index]
        if res.shape[1] < 7:
            out = [Detection(d.box_px, round(float(p), 6)) for d, p in zip(proposals, prob) if p >= self.threshold]
            out.sort(key=lambda d: (-d.score, d.box_px))
        else:  # refined boxes, then the weaker of two that overlap dropped
            cand = [Detection(tuple(round(v, 3) for v in refine(d.box_px, res[i, 3:7])), round(float(p), 6))
                    for i, (d, p) in enumerate(zip(proposals, prob)) if p >= self.threshold]
            cand.sort(key=lambda d: (-d.score, d.box_px))
            out = []
            for d in cand:
                if all(iou(d.box_px, k.box_px) < NMS_IOU for k in out):
                    out.append(d)
        self.verify_cpu_s += time.thread_time() - t0
        return out[:self.max_detections]

    # ----- the interface -----
    def scan(self, image_bgr: np.ndarray, ctx: FrameContext | None = None, window: SearchWindow | None = None) -> Scan:
        """:meth:`detect`'s detections and the raw ones (:class:`Scan`); ``ctx`` is not needed."""
        img = np.asarray(image_bgr)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
            raise ValueError(f"image_bgr must be (H, W[, 3|4]) uint8, got shape {img.shape} dtype {img.dtype}")
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        H, W = img.shape[:2]
        if (W, H) != (self.camera.width_px, self.camera.height_px):
            raise ValueError(f"image is {W}x{H} px, the camera {self.camera.width_px}x{self.camera.height_px}")
        if window is None:
            x0, y0, x1, y1 = 0, 0, W, H
        else:
            rx, ry, rw, rh = window.roi_px
            # on the whole frame's grid of 32 px blocks (so its cells are the whole-frame scan's)
            x0 = max(0, rx - WINDOW_CONTEXT_PX) // BLOCK * BLOCK
            y0 = max(0, ry - WINDOW_CONTEXT_PX) // BLOCK * BLOCK
            x1 = min(-(-min(W, rx + rw + WINDOW_CONTEXT_PX) // BLOCK) * BLOCK, W)
            y1 = min(-(-min(H, ry + rh + WINDOW_CONTEXT_PX) // BLOCK) * BLOCK, H)
        part = img[y0:y1, x0:x1]
        ph, pw = -(-part.shape[0] // BLOCK) * BLOCK, -(-part.shape[1] // BLOCK) * BLOCK
        if (ph, pw) != part.shape[:2]:
            part = cv2.copyMakeBorder(part, 0, ph - part.shape[0], 0, pw - part.shape[1], cv2.BORDER_REPLICATE)
        maps = self._maps(part)
        if self._second is None:
            raw = self._peaks(maps, float(x0), float(y0), self.threshold, self.max_detections)
            kept = raw
        else:
            raw = self._peaks(maps, float(x0), float(y0), self.proposal_threshold, MAX_PROPOSALS)
            kept = self._rescore(img, raw)
        if window is not None:
            kept = self._in_window(kept, window)
        return Scan(kept, raw)

    def _in_window(self, dets: list[Detection], window: SearchWindow) -> list[Detection]:
        rx, ry, rw, rh = window.roi_px
        ew, eh = window.box_px[2], window.box_px[3]
        size = math.sqrt(max(ew * eh, 1e-6))
        lo, hi = self.window_size_ratio
        out = []
        for d in dets:
            cx, cy = d.center_px
            r = math.sqrt(d.box_px[2] * d.box_px[3]) / size
            if rx <= cx < rx + rw and ry <= cy < ry + rh and lo <= r <= hi:
                out.append(d)
        return out

    def detect(self, image_bgr: np.ndarray, ctx: FrameContext | None = None, window: SearchWindow | None = None
               ) -> list[Detection]:
        s = self.scan(image_bgr, ctx, window)
        self.last_scan = s
        return s.kept
