"""Train the learned target detector (:class:`services.tracker.learned.LearnedDetector`) and export it to ONNX.

Needs the training extra (``pip install -e '.[train]'``: torch, onnx) and the
crops of :mod:`render_dataset` (``--split train``, one or more shards); the
detection threshold is chosen on its ``--split val`` frames (training
families, other seeds), never on the held-out families.

The network (:class:`CenterNet`, about 0.2 M parameters) is fully
convolutional: it takes a BGR image (0..255, any size that is a multiple of
32 px; the camera's 640 x 480) and gives, at a stride of 8 px, a centre
heatmap per class (0 pedestrian, 1 vehicle; logits), the centre's offset
within its cell (2 channels, in cells) and the box's log width and height
(2 channels, log of the size in cells): CenterNet's detection head on a small
backbone (a 4 x 4 stride-4 stem at full resolution, so a 10 px figure still
spans a few input cells; depthwise-separable blocks down to stride 32 and back
up to stride 8 by nearest upsampling and addition).

Training: 192 x 160 windows of the 320 x 240 crops (seven in ten holding a
target where the crop has one), mirrored at random, with brightness, contrast, white-balance, saturation, blur and noise
jitter; focal loss on the heatmaps (CenterNet's, Gaussian splats sized by the
box), L1 on offset and log size at the centre cells; ignore boxes (module
notes of :mod:`render_dataset`) and targets under 8 px both ways (specks no
detector can tell from the ground) are left out of the heatmap loss. AdamW with a
cosine schedule over ``--steps`` batches; one seed (``--seed``) fixes the initialisation, the order and
the augmentation.

Usage (the shipped model's two stages; services/tracker/data/README.md)::

    python services/tracker/training/train_learned.py --train build/learned/train{1,2,3,4} \\
        --steps 3000 --lr 3e-3 --seed 0 --out build/learned/model2/learned_detector.onnx
    python services/tracker/training/train_learned.py --train build/learned/train{1,2,3,4} \\
        --steps 2000 --lr 1.5e-3 --seed 1 --init build/learned/model2/learned_detector.pt \\
        --out services/tracker/data/learned_detector.onnx
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

try:
    import torch  # noqa: E402
    import torch.nn as nn  # noqa: E402
    import torch.nn.functional as F  # noqa: E402
except ImportError as exc:  # pragma: no cover - the message is the point
    raise SystemExit("train_learned.py needs torch: pip install -e '.[train]'") from exc

STRIDE = 8
N_CLASSES = 2
WIN_W, WIN_H = 192, 160  # training windows [px]
CROP_W, CROP_H = 320, 240  # stored crops [px] (render_dataset.py)
MIN_TRAIN_PX = 8  # targets whose box is smaller than this both ways are ignore boxes in training [px]
TARGET_WINDOW_SHARE = 0.7  # windows placed to hold a target, where the crop has one
# Least spread of a target's Gaussian splat [cells]. A walker is narrower than a cell: with a
# smaller spread the cells beside its centre cell count as full negatives, and a centre near a
# cell border leaves the network unsure which of two cells to fire (it learns ~0.4 on both).
SIGMA_MIN_CELLS = 0.7
HARD_MIN_SCORE = 0.35  # a crop whose strongest false peak reaches this is a hard negative (mine_hard)


def _cbr(i: int, o: int, k: int = 3, s: int = 1, groups: int = 1, dilation: int = 1) -> nn.Sequential:
    pad = dilation * (k - 1) // 2 if k % 2 else 0
    return nn.Sequential(nn.Conv2d(i, o, k, s, pad, dilation=dilation, groups=groups, bias=False),
                         nn.BatchNorm2d(o), nn.ReLU(inplace=True))


def _sep(i: int, o: int, s: int = 1, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 (stride ``s``) then pointwise ``i -> o``."""
    return nn.Sequential(_cbr(i, i, 3, s, groups=i, dilation=dilation), _cbr(i, o, 1))


class Residual(nn.Module):
    def __init__(self, block: nn.Module):
        super().__init__()
        self.block = block

    def forward(self, x):
        return x + self.block(x)


class CenterNet(nn.Module):
    """The detector network (module notes). Input (N, 3, H, W) BGR 0..255; output (N, 6, H/8, W/8)."""

    def __init__(self, widths=(16, 32, 64, 128)):
        super().__init__()
        c0, c1, c2, c3 = widths
        self.stem = _cbr(3, c0, 4, 4)  # /4
        self.b1 = Residual(_sep(c0, c0))
        self.d2 = _sep(c0, c1, 2)  # /8
        self.b2 = nn.Sequential(Residual(_sep(c1, c1)), Residual(_sep(c1, c1)))
        self.d3 = _sep(c1, c2, 2)  # /16
        self.b3 = nn.Sequential(Residual(_sep(c2, c2)), Residual(_sep(c2, c2)))
        self.d4 = _sep(c2, c3, 2)  # /32
        self.b4 = nn.Sequential(Residual(_sep(c3, c3)), Residual(_sep(c3, c3)))
        self.u4 = _cbr(c3, c2, 1)
        self.u3 = _cbr(c2, c1, 1)
        self.head = nn.Sequential(Residual(_sep(c1, c1)), nn.Conv2d(c1, N_CLASSES + 4, 1))
        self.normalise = True  # x / 255 - 0.5 in the graph; export folds it into the stem's weights
        nn.init.constant_(self.head[-1].bias[:N_CLASSES], -4.6)  # prior 0.01 on the heatmaps

    def forward(self, x):
        if self.normalise:
            x = x * (1.0 / 255.0) - 0.5
        x = self.b1(self.stem(x))
        f2 = self.b2(self.d2(x))
        f3 = self.b3(self.d3(f2))
        f4 = self.b4(self.d4(f3))
        f3 = f3 + F.interpolate(self.u4(f4), scale_factor=2.0, mode="nearest")
        f2 = f2 + F.interpolate(self.u3(f3), scale_factor=2.0, mode="nearest")
        return self.head(f2)


# ----------------------------------------------------------------------------- data
class Crops:
    """The training crops of one or more shards (memory-mapped) and their labels."""

    def __init__(self, dirs):
        self.images, self.labels = [], []
        for d in dirs:
            d = Path(d)
            lines = []
            for x in (d / "labels.jsonl").read_text().splitlines():
                try:
                    lines.append(json.loads(x))
                except json.JSONDecodeError:  # a shard whose writer was stopped: its complete lines
                    break
            mm = np.memmap(d / "crops.u8", dtype=np.uint8, mode="r")
            n = min(len(lines), mm.size // (CROP_H * CROP_W * 3))
            self.images.append(mm[:n * CROP_H * CROP_W * 3].reshape(n, CROP_H, CROP_W, 3))
            self.labels += [(len(self.images) - 1, i, lines[i]["objects"]) for i in range(n)]

    def __len__(self) -> int:
        return len(self.labels)

    def get(self, k: int) -> tuple[np.ndarray, list]:
        s, i, objs = self.labels[k]
        return self.images[s][i], objs


def _gaussian(hm: np.ndarray, cx: float, cy: float, sx: float, sy: float) -> None:
    h, w = hm.shape
    x0, x1 = max(0, int(cx - 3 * sx)), min(w, int(cx + 3 * sx) + 2)
    y0, y1 = max(0, int(cy - 3 * sy)), min(h, int(cy + 3 * sy) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    xs = np.arange(x0, x1) + 0.5
    ys = np.arange(y0, y1) + 0.5
    g = np.exp(-((xs[None, :] - cx) ** 2) / (2 * sx * sx) - ((ys[:, None] - cy) ** 2) / (2 * sy * sy))
    np.maximum(hm[y0:y1, x0:x1], g, out=hm[y0:y1, x0:x1])


def targets(objects, w: int, h: int, sigma_min: float = SIGMA_MIN_CELLS):
    """(heatmaps (C, h/8, w/8), heatmap weight (h/8, w/8), regression targets (4, h/8, w/8), regression mask)
    for boxes ``objects`` [px] in a ``w`` x ``h`` window."""
    gh, gw = h // STRIDE, w // STRIDE
    hm = np.zeros((N_CLASSES, gh, gw), np.float32)
    weight = np.ones((gh, gw), np.float32)
    reg = np.zeros((4, gh, gw), np.float32)
    mask = np.zeros((gh, gw), np.float32)
    for o in objects:
        x, y, bw, bh = o["box"]
        if o["ignore"]:
            c0, r0 = max(0, int(x / STRIDE)), max(0, int(y / STRIDE))
            c1, r1 = min(gw, int(math.ceil((x + bw) / STRIDE))), min(gh, int(math.ceil((y + bh) / STRIDE)))
            weight[r0:r1, c0:c1] = 0.0
            continue
        cx, cy = (x + bw / 2) / STRIDE, (y + bh / 2) / STRIDE
        i, j = int(cx), int(cy)
        if not (0 <= i < gw and 0 <= j < gh):
            continue
        _gaussian(hm[o["class"]], cx, cy, max(sigma_min, bw / STRIDE / 6),
                  max(sigma_min, bh / STRIDE / 6))
        hm[o["class"], j, i] = 1.0
        reg[:, j, i] = (cx - i, cy - j, math.log(max(bw, 1.0) / STRIDE), math.log(max(bh, 1.0) / STRIDE))
        mask[j, i] = 1.0
    return hm, weight, reg, mask


def augment(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photometric jitter of a BGR uint8 window (float32 out, 0..255)."""
    x = img.astype(np.float32)
    if rng.random() < 0.8:
        gains = rng.uniform(0.85, 1.15, 3).astype(np.float32) * np.float32(rng.uniform(0.6, 1.4))
        x = x * gains + np.float32(rng.uniform(-25, 25))
    if rng.random() < 0.3:  # contrast
        m = x.mean()
        x = (x - m) * np.float32(rng.uniform(0.6, 1.4)) + m
    if rng.random() < 0.15:  # desaturate
        g = x.mean(axis=2, keepdims=True)
        x = g + (x - g) * np.float32(rng.uniform(0.0, 0.7))
    if rng.random() < 0.15:
        import cv2
        x = cv2.GaussianBlur(x, (3, 3), float(rng.uniform(0.4, 1.0)))
    if rng.random() < 0.3:
        x = x + rng.standard_normal(x.shape, dtype=np.float32) * np.float32(rng.uniform(1, 6))
    return np.clip(x, 0, 255)


def _window_origin(objs, rng: np.random.Generator) -> tuple[int, int]:
    """A training window's corner in its crop: holding a random scorable target (when there is one)
    in ``TARGET_WINDOW_SHARE`` of the windows, anywhere otherwise."""
    pos = [o for o in objs if not o["ignore"] and max(o["box"][2], o["box"][3]) >= MIN_TRAIN_PX]
    if pos and rng.random() < TARGET_WINDOW_SHARE:
        x, y, w, h = pos[int(rng.integers(len(pos)))]["box"]
        lo_x, hi_x = max(0, math.ceil(x + w - WIN_W)), min(CROP_W - WIN_W, int(x))
        lo_y, hi_y = max(0, math.ceil(y + h - WIN_H)), min(CROP_H - WIN_H, int(y))
        if lo_x <= hi_x and lo_y <= hi_y:
            return int(rng.integers(lo_x, hi_x + 1)), int(rng.integers(lo_y, hi_y + 1))
    return int(rng.integers(0, CROP_W - WIN_W + 1)), int(rng.integers(0, CROP_H - WIN_H + 1))


def _window_around(px: float, py: float, rng: np.random.Generator) -> tuple[int, int]:
    """A training window's corner in its crop, the window holding the point (``px``, ``py``) [px]."""
    lo_x, hi_x = max(0, math.ceil(px - WIN_W + 8)), min(CROP_W - WIN_W, int(px - 8))
    lo_y, hi_y = max(0, math.ceil(py - WIN_H + 8)), min(CROP_H - WIN_H, int(py - 8))
    x0 = int(rng.integers(lo_x, hi_x + 1)) if lo_x <= hi_x else int(np.clip(px - WIN_W / 2, 0, CROP_W - WIN_W))
    y0 = int(rng.integers(lo_y, hi_y + 1)) if lo_y <= hi_y else int(np.clip(py - WIN_H / 2, 0, CROP_H - WIN_H))
    return x0, y0


def mine_hard(model: "CenterNet", data: Crops, crops, min_score: float = HARD_MIN_SCORE, log=print
              ) -> list[tuple[int, float, float, float]]:
    """The crops (of the indices ``crops``) where ``model`` fires on no target: [(crop, x, y, score)]
    of each crop's strongest pedestrian or vehicle heatmap peak at or above ``min_score`` that lies
    farther than a cell from every object box (ignore boxes included), strongest first. Runs the
    exported network through ``cv2.dnn``, as the tracker does (several times faster than torch here)."""
    import tempfile

    import cv2

    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mine.onnx"
        export_onnx(copy_to_contiguous(model), path)
        net = cv2.dnn.readNetFromONNX(str(path))
    model.train()
    out = []
    pad = -CROP_H % 32  # the network's sides are multiples of 32 px: edge rows below, cut off after
    for k in crops:
        img, objs = data.get(int(k))
        blob = np.pad(img, ((0, pad), (0, 0), (0, 0)), mode="edge").transpose(2, 0, 1)[None].astype(np.float32)
        net.setInput(blob)
        logit = net.forward()[0, :N_CLASSES, :CROP_H // STRIDE].max(axis=0)
        for o in objs:
            bx, by, bw, bh = o["box"]
            c0, r0 = max(0, int(bx / STRIDE) - 1), max(0, int(by / STRIDE) - 1)
            c1, r1 = int(math.ceil((bx + bw) / STRIDE)) + 1, int(math.ceil((by + bh) / STRIDE)) + 1
            logit[r0:r1, c0:c1] = -1e9
        j, i = np.unravel_index(int(logit.argmax()), logit.shape)
        score = 1.0 / (1.0 + math.exp(-float(logit[j, i])))
        if score >= min_score:
            out.append((int(k), (i + 0.5) * STRIDE, (j + 0.5) * STRIDE, score))
    out.sort(key=lambda h: -h[3])
    log(f"[train_learned] mined {len(out)} of {len(crops)} crops with a false peak >= {min_score} "
        f"({(time.time() - t0) / 60:.1f} min)", flush=True)
    return out


def copy_to_contiguous(model: "CenterNet") -> "CenterNet":
    """An eval-mode copy of ``model`` in the default memory format (what the exporter takes)."""
    import copy

    return copy.deepcopy(model).to(memory_format=torch.contiguous_format).eval()


def batch(data: Crops, idx, rng: np.random.Generator, points=None):
    """A training batch of the crops ``idx``; ``points`` (None, or per crop None or the (x, y) [px]
    of a false peak, :func:`mine_hard`) places those crops' windows around that point."""
    ims, hms, ws, regs, masks = [], [], [], [], []
    for n, k in enumerate(idx):
        img, objs = data.get(int(k))
        if points is not None and points[n] is not None:
            x0, y0 = _window_around(*points[n], rng)
        else:
            x0, y0 = _window_origin(objs, rng)
        win = img[y0:y0 + WIN_H, x0:x0 + WIN_W]
        out = []
        for o in objs:
            x, y, w, h = o["box"]
            a0, b0 = max(x, x0), max(y, y0)
            a1, b1 = min(x + w, x0 + WIN_W), min(y + h, y0 + WIN_H)
            if a1 <= a0 or b1 <= b0:
                continue
            share = (a1 - a0) * (b1 - b0) / max(w * h, 1e-9)
            out.append({"class": o["class"], "box": (a0 - x0, b0 - y0, a1 - a0, b1 - b0),
                        "ignore": o["ignore"] or share < 0.6 or max(w, h) < MIN_TRAIN_PX})
        if rng.random() < 0.5:
            win = win[:, ::-1]
            out = [{**o, "box": (WIN_W - o["box"][0] - o["box"][2], *o["box"][1:])} for o in out]
        ims.append(augment(win, rng).transpose(2, 0, 1))
        hm, w, reg, mask = targets(out, WIN_W, WIN_H)
        hms.append(hm)
        ws.append(w)
        regs.append(reg)
        masks.append(mask)
    return tuple(torch.from_numpy(np.stack(a)) for a in (ims, hms, ws, regs, masks))


def loss_fn(out, hm, weight, reg, mask):
    """(total, heatmap, regression) loss of a batch."""
    logits = out[:, :N_CLASSES]
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = (hm >= 0.999).float()
    neg_w = (1 - hm) ** 4
    w = weight[:, None]
    lpos = -(torch.log(p) * (1 - p) ** 2 * pos * w).sum()
    lneg = -(torch.log(1 - p) * p ** 2 * neg_w * (1 - pos) * w).sum()
    npos = pos.sum().clamp(min=1.0)
    lhm = (lpos + lneg) / npos
    m = mask[:, None]
    r = out[:, N_CLASSES:]
    lreg = (F.l1_loss(r[:, :2], reg[:, :2], reduction="none") * m).sum() / m.sum().clamp(min=1.0)
    lsize = (F.l1_loss(r[:, 2:], reg[:, 2:], reduction="none") * m).sum() / m.sum().clamp(min=1.0)
    return lhm + lreg + lsize, lhm, lreg + lsize


def fold_input_scaling(model: CenterNet) -> CenterNet:
    """A copy of ``model`` that takes the image as it is (0..255): the ``x / 255 - 0.5`` of its input
    folded into the stem convolution (unpadded, so exactly: W' = W / 255, b' = -0.5 sum W)."""
    import copy

    m = copy.deepcopy(model).eval()
    conv = m.stem[0]
    new = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, bias=True)
    with torch.no_grad():
        new.weight.copy_(conv.weight / 255.0)
        new.bias.copy_(-0.5 * conv.weight.sum(dim=(1, 2, 3)))
    m.stem[0] = new
    m.normalise = False
    return m


def export_onnx(model: CenterNet, path: Path) -> None:
    """The model (eval mode, input scaling folded in, batch norm folded by the exporter) as ONNX, input
    ``image`` (1, 3, H, W) BGR 0..255, output ``maps`` (1, 6, H/8, W/8)."""
    model = fold_input_scaling(model)
    x = torch.zeros(1, 3, 480, 640)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(model, x, str(path), opset_version=13, dynamo=False, input_names=["image"],
                      output_names=["maps"], do_constant_folding=True,
                      dynamic_axes={"image": {2: "height", 3: "width"}, "maps": {2: "rows", 3: "cols"}})


def train(dirs, out: Path, steps: int, seed: int, batch_size: int, lr: float, threads: int, log=print,
          init: Path | None = None, hard_share: float = 0.0, mine_every: int = 2000, mine_crops: int = 4000) -> dict:
    """Train for ``steps`` batches (AdamW, linear warm-up then cosine decay), from the weights ``init``
    (.pt of an earlier run) when given, save ``out`` (.onnx) and the weights beside it (.pt); returns
    the run's figures. With ``hard_share`` > 0 that share of each batch is drawn from the hard
    negatives (:func:`mine_hard` on ``mine_crops`` crops drawn at random), mined again every
    ``mine_every`` steps."""
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    data = Crops(dirs)
    model = CenterNet()
    if init is not None:
        model.load_state_dict(torch.load(init))
    model = model.to(memory_format=torch.channels_last)  # 3x faster convolutions on the CPU
    n_params = sum(p.numel() for p in model.parameters())
    log(f"[train_learned] {len(data)} crops, {n_params} parameters, {steps} steps", flush=True)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    t0 = time.time()
    hist = []
    order, pos = rng.permutation(len(data)), 0
    n_hard = int(round(hard_share * batch_size))
    hard, hard_keys, mined = None, [], []
    model.train()
    for step in range(steps):
        if n_hard and step % mine_every == 0:
            found = mine_hard(model, data, rng.choice(len(data), min(mine_crops, len(data)), replace=False), log=log)
            mined.append(len(found))
            hard = {k: (x, y) for k, x, y, _ in found}
            hard_keys = np.array(sorted(hard), dtype=np.int64)
        if pos + batch_size > len(order):
            order, pos = rng.permutation(len(data)), 0
        idx = order[pos:pos + batch_size - (n_hard if len(hard_keys) else 0)]
        pos += len(idx)
        points = None
        if n_hard and len(hard_keys):
            extra = rng.choice(hard_keys, n_hard)
            points = [None] * len(idx) + [hard[int(k)] for k in extra]
            idx = np.concatenate([idx, extra])
        x, hm, w, reg, mask = batch(data, idx, rng, points)
        warm = min(1.0, (step + 1) / 100)
        for g in opt.param_groups:
            g["lr"] = lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * step / steps)))
        loss, lhm, lreg = loss_fn(model(x.contiguous(memory_format=torch.channels_last)), hm, w, reg, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append((float(lhm.detach()), float(lreg.detach())))
        if (step + 1) % 100 == 0:
            a = np.mean(hist[-100:], axis=0)
            log(f"[train_learned] step {step + 1}/{steps} heatmap {a[0]:.3f} box {a[1]:.3f} "
                f"lr {opt.param_groups[0]['lr']:.2e} {(time.time() - t0) / 60:.1f} min", flush=True)
        if (step + 1) % 500 == 0 or step + 1 == steps:
            torch.save(model.state_dict(), out.with_suffix(".pt"))
    model = model.to(memory_format=torch.contiguous_format)
    export_onnx(model, out)
    return {"steps": steps, "batch": batch_size, "window_px": [WIN_W, WIN_H], "crops": len(data),
            "parameters": n_params, "minutes": round((time.time() - t0) / 60, 1), "lr": lr, "seed": seed,
            "threads": threads, "init": None if init is None else str(init), "sigma_min_cells": SIGMA_MIN_CELLS,
            "hard_share": hard_share, "mine_every": mine_every, "mine_crops": mine_crops, "hard_crops_mined": mined,
            "final_heatmap_loss": round(float(np.mean([h[0] for h in hist[-200:]])), 4),
            "final_box_loss": round(float(np.mean([h[1] for h in hist[-200:]])), 4)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", nargs="+", type=Path, required=True, help="render_dataset.py --split train folders")
    ap.add_argument("--out", type=Path, default=ROOT / "services/tracker/data/learned_detector.onnx")
    ap.add_argument("--steps", type=int, default=3000, help="training batches")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init", type=Path, default=None, help="start from these weights (.pt of an earlier run)")
    ap.add_argument("--hard-share", type=float, default=0.0,
                    help="share of each batch drawn from the mined hard negatives (0: no mining)")
    ap.add_argument("--mine-every", type=int, default=2000, help="steps between two minings")
    ap.add_argument("--mine-crops", type=int, default=4000, help="crops (drawn at random) searched at each mining")
    ap.add_argument("--export", type=Path, default=None, metavar="PT",
                    help="only export these weights (.pt) to --out (.onnx), no training")
    a = ap.parse_args(argv)
    if a.export is not None:
        model = CenterNet()
        model.load_state_dict(torch.load(a.export))
        export_onnx(model.eval(), a.out)
        return 0
    if not 0.0 <= a.hard_share < 1.0:
        raise SystemExit(f"--hard-share {a.hard_share} must be in [0, 1)")
    info = train(a.train, a.out, a.steps, a.seed, a.batch, a.lr, a.threads, init=a.init,
                 hard_share=a.hard_share, mine_every=a.mine_every, mine_crops=a.mine_crops)
    info["train"] = [str(p) for p in a.train]
    a.out.with_suffix(".train.json").write_text(json.dumps(info, indent=2) + "\n")
    print(json.dumps(info, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
