"""Train the learned detector's second stage: a small classifier of the heatmap's proposals.

The first stage (:mod:`train_learned`'s network) sees the image through a
4 x 4 px stride-4 stem: cheap on the whole frame, but a walker 10-20 px tall
is then a few cells, and crates, bins and parked UAVs of that size fire it
too. The second stage looks again, at full resolution, at each proposal only
(a heatmap peak at or above the proposal threshold): a square patch centred
on the proposal, of side :func:`patch_side` (twice the proposed box's longer
side, 16-192 px), resampled to :data:`PATCH` px, classified by a small CNN
(:class:`PatchNet`) into background, pedestrian and vehicle (softmax). The
detector keeps a proposal when the second stage's probability of the
target's class reaches its threshold (:mod:`services.tracker.learned`).

Training samples: the first stage's proposals on the training crops
(:mod:`render_dataset` ``--split train``; training families only) at
``--proposal-threshold``: a proposal is of a class when its box overlaps a
scorable target of that class at IoU >= 0.3, background when it overlaps no
object at IoU >= 0.1 (ignore boxes included), left out otherwise; and every
scorable target's true box, its centre and size jittered, as one more
positive. Crops mirrored at random, with the first stage's photometric jitter.

Usage (after ``train_learned.py``; the shipped pair, services/tracker/data/README.md)::

    python services/tracker/training/train_second_stage.py --train build/learned/train{1,2,3,4} \\
        --first services/tracker/data/learned_detector.onnx --out services/tracker/data/learned_second.onnx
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

import cv2  # noqa: E402
import numpy as np  # noqa: E402

try:
    import torch  # noqa: E402
    import torch.nn as nn  # noqa: E402
    import torch.nn.functional as F  # noqa: E402
except ImportError as exc:  # pragma: no cover - the message is the point
    raise SystemExit("train_second_stage.py needs torch: pip install -e '.[train]'") from exc

from services.tracker.learned import PATCH, box_deltas, patch  # noqa: E402
from services.tracker.metrics import iou  # noqa: E402
from services.tracker.training.train_learned import CROP_H, CROP_W, Crops, augment  # noqa: E402

MATCH_IOU = 0.3  # a proposal overlapping a scorable target this much is of its class
BACKGROUND_IOU = 0.1  # one overlapping no object this much is background
NEAR_IOU = 0.1  # with the box refinement: one centred in a scorable target's box and overlapping it this much is of its class
N_OUT = 3  # background, pedestrian, vehicle
N_DELTAS = 4  # the box refinement (services.tracker.learned.box_deltas)
BOX_LOSS_WEIGHT = 2.0  # of the refinement's smooth L1 loss beside the classification's cross entropy


class PatchNet(nn.Module):
    """(N, 3, PATCH, PATCH) BGR 0..255 -> (N, 3) class logits (background, pedestrian, vehicle), then,
    with ``regress``, (N, 4) box refinements (:func:`services.tracker.learned.box_deltas`)."""

    def __init__(self, widths=(16, 32, 48), regress: bool = False):
        super().__init__()
        a, b, c = widths

        def cbr(i, o, s=1):
            return nn.Sequential(nn.Conv2d(i, o, 3, s, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True))

        self.body = nn.Sequential(cbr(3, a), cbr(a, a, 2), cbr(a, b), cbr(b, b, 2), cbr(b, c), cbr(c, c, 2))
        self.fc = nn.Linear(c, N_OUT + (N_DELTAS if regress else 0))
        self.regress = regress
        self.normalise = True

    def forward(self, x):
        if self.normalise:
            x = x * (1.0 / 255.0) - 0.5
        return self.fc(self.body(x).mean(dim=(2, 3)))


class Exportable(nn.Module):
    """PatchNet taking 0..255 input and giving softmax probabilities, then the box refinements if it
    has them (the ONNX graph: (N, 3) or (N, 7))."""

    def __init__(self, net: PatchNet):
        super().__init__()
        self.net = net

    def forward(self, x):
        y = self.net(x)
        p = F.softmax(y[:, :N_OUT], dim=1)
        return torch.cat([p, y[:, N_OUT:]], dim=1) if self.net.regress else p


def proposals(first: Path, data: Crops, threshold: float, log=print, near: bool = False
              ) -> list[tuple[int, tuple, int, tuple | None]]:
    """[(crop, box, label, true box)] of the first stage's proposals on every crop (module notes);
    label 0 background (true box None), 1 pedestrian, 2 vehicle (the matched target's box). With
    ``near`` a proposal whose centre lies in a scorable target's box and that overlaps it at IoU >=
    :data:`NEAR_IOU` is of its class too (the box refinement learns to correct it)."""
    from shared.camera import Camera
    from services.tracker.learned import LearnedDetector

    pad = -CROP_H % 32
    cam = Camera(hfov_rad=2.0, width_px=CROP_W, height_px=CROP_H + pad)
    dets = [LearnedDetector(cam, threshold=threshold, kind=k, model_path=first, max_detections=20,
                            second_stage=None) for k in ("pedestrian", "vehicle")]
    out = []
    t0 = time.time()
    for k in range(len(data)):
        img, objs = data.get(k)
        img = np.pad(img, ((0, pad), (0, 0), (0, 0)), mode="edge")
        boxes = []
        for det in dets:
            for d in det.scan(img).raw:
                if d.box_px[1] + d.box_px[3] / 2 < CROP_H:
                    boxes.append(d.box_px)
        for b in boxes:
            best = max((iou(b, tuple(o["box"])) for o in objs), default=0.0)
            cx, cy = b[0] + b[2] / 2, b[1] + b[3] / 2
            match = None
            for o in sorted((o for o in objs if not o["ignore"]), key=lambda o: -iou(b, tuple(o["box"]))):
                ox, oy, ow, oh = o["box"]
                v = iou(b, tuple(o["box"]))
                if v >= MATCH_IOU or (near and v >= NEAR_IOU and ox <= cx <= ox + ow and oy <= cy <= oy + oh):
                    match = o
                break
            if match is not None:
                out.append((k, b, 1 + match["class"], tuple(match["box"])))
            elif best < BACKGROUND_IOU:
                out.append((k, b, 0, None))
        if (k + 1) % 5000 == 0:
            log(f"[second_stage] proposals on {k + 1}/{len(data)} crops: {len(out)} ({time.time() - t0:.0f} s)",
                flush=True)
    return out


def truths(data: Crops) -> list[tuple[int, tuple, int, tuple]]:
    """[(crop, true box, label, true box)] of every scorable target of the crops at least 8 px tall or wide."""
    out = []
    for k in range(len(data)):
        for o in data.get(k)[1]:
            if not o["ignore"] and max(o["box"][2], o["box"][3]) >= 8:
                out.append((k, tuple(o["box"]), 1 + o["class"], tuple(o["box"])))
    return out


def sample(data: Crops, item, rng: np.random.Generator, jitter: float) -> tuple[np.ndarray, tuple]:
    """(patch (3, PATCH, PATCH) float, box deltas of the item's true box, zeros for background) of an
    item, its box jittered by ``jitter`` (the spread of the centre's shift relative to the box's size;
    of the log sizes 1.25 times that; 0: none) and the patch mirrored at random."""
    k, (x, y, w, h), label, true = item
    img = data.get(k)[0]
    if jitter > 0:
        cx, cy = x + w / 2 + rng.normal(0, jitter) * w, y + h / 2 + rng.normal(0, jitter) * h
        w, h = w * math.exp(rng.normal(0, 1.25 * jitter)), h * math.exp(rng.normal(0, 1.25 * jitter))
        x, y = cx - w / 2, cy - h / 2
    p = patch(img, (x, y, w, h))
    d = box_deltas((x, y, w, h), true) if true is not None else (0.0, 0.0, 0.0, 0.0)
    if rng.random() < 0.5:
        p = p[:, ::-1]
        d = (-d[0], *d[1:])
    return augment(p, rng).transpose(2, 0, 1), d


def train(dirs, first: Path, out: Path, steps: int, seed: int, batch_size: int, lr: float, threads: int,
          proposal_threshold: float, widths=(16, 32, 48), log=print, regress: bool = False,
          true_jitter: float = 0.12, init: Path | None = None, cache: Path | None = None) -> dict:
    """Train for ``steps`` batches (AdamW, linear warm-up then cosine decay), from the weights ``init``
    (.pt of an earlier run with the same widths; of a classifier alone, its weights and a refinement
    starting at zero) when given; with ``regress`` the box refinement too
    (near proposals of a class, :func:`proposals`, and the true boxes jittered by ``true_jitter``).
    ``cache``: a JSON file of the proposals, read if it exists (it must come from the same first
    stage, crops and settings), written otherwise."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    data = Crops(dirs)
    if cache is not None and Path(cache).is_file():
        props = [(k, tuple(b), lab, None if t is None else tuple(t)) for k, b, lab, t in json.loads(Path(cache).read_text())]
    else:
        props = proposals(first, data, proposal_threshold, log=log, near=regress)
        if cache is not None:
            Path(cache).write_text(json.dumps(props))
    pos_true = truths(data)
    counts = np.bincount([p[2] for p in props], minlength=N_OUT)
    log(f"[second_stage] {len(props)} proposals (background, pedestrian, vehicle: {counts.tolist()}), "
        f"{len(pos_true)} true boxes", flush=True)
    cls_idx = np.array([i for i, p in enumerate(props) if p[2] > 0], dtype=np.int64)  # proposals of a class
    model = PatchNet(tuple(widths), regress=regress)
    if init is not None:
        state = torch.load(init)
        if regress and state["fc.weight"].shape[0] == N_OUT:  # a classifier alone: its weights, the refinement's start at 0
            fw, fb = torch.zeros_like(model.fc.weight), torch.zeros_like(model.fc.bias)
            fw[:N_OUT], fb[:N_OUT] = state["fc.weight"], state["fc.bias"]
            state = {**state, "fc.weight": fw, "fc.bias": fb}
        model.load_state_dict(state)
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    t0 = time.time()
    hist = []
    model.train()
    for step in range(steps):
        warm = min(1.0, (step + 1) / 100)
        for g in opt.param_groups:
            g["lr"] = lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * step / steps)))
        # Half proposals as they come (mostly background), a quarter true boxes and a quarter
        # proposals of a class, both jittered.
        n_true = batch_size // 4
        items = [(props[i], 0.0) for i in rng.integers(0, len(props), batch_size - 2 * n_true)]
        items += [(pos_true[i], true_jitter) for i in rng.integers(0, len(pos_true), n_true)]
        items += [(props[i], 0.12) for i in rng.choice(cls_idx, n_true)] if len(cls_idx) else []
        got = [sample(data, it, rng, jitter=j) for it, j in items]
        x = torch.from_numpy(np.stack([g[0] for g in got]).astype(np.float32))
        y = torch.tensor([it[2] for it, _ in items])
        res = model(x)
        loss = F.cross_entropy(res[:, :N_OUT], y)
        if regress:
            d = torch.tensor([g[1] for g in got], dtype=torch.float32)
            m = (y > 0).float()[:, None]
            loss = loss + BOX_LOSS_WEIGHT * (F.smooth_l1_loss(res[:, N_OUT:], d, reduction="none", beta=0.1)
                                             * m).sum() / m.sum().clamp(min=1.0) / N_DELTAS
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(float(loss.detach()))
        if (step + 1) % 200 == 0:
            log(f"[second_stage] step {step + 1}/{steps} loss {np.mean(hist[-200:]):.4f} "
                f"{(time.time() - t0) / 60:.1f} min", flush=True)
        if (step + 1) % 1000 == 0:
            torch.save(model.state_dict(), out.with_suffix(".pt"))
    model.eval()
    export(model, out)
    torch.save(model.state_dict(), out.with_suffix(".pt"))
    return {"steps": steps, "batch": batch_size, "lr": lr, "seed": seed, "threads": threads, "widths": list(widths),
            "parameters": n_params, "patch_px": PATCH, "proposal_threshold": proposal_threshold,
            "regress": regress, "true_jitter": true_jitter, "init": None if init is None else str(init),
            "proposals": counts.tolist(), "true_boxes": len(pos_true), "first_stage": str(first),
            "minutes": round((time.time() - t0) / 60, 1), "final_loss": round(float(np.mean(hist[-200:])), 4)}

def export(model: PatchNet, path: Path) -> None:
    """``model`` as ONNX: input ``patches`` (N, 3, PATCH, PATCH) BGR 0..255, output ``probs`` (N, 3), or
    (N, 7) with the box refinement (probabilities, then :func:`services.tracker.learned.box_deltas`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(Exportable(model).eval(), torch.zeros(1, 3, PATCH, PATCH), str(path), opset_version=13,
                      dynamo=False, input_names=["patches"], output_names=["probs"], do_constant_folding=True,
                      dynamic_axes={"patches": {0: "n"}, "probs": {0: "n"}})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", nargs="+", type=Path, required=True, help="render_dataset.py --split train folders")
    ap.add_argument("--first", type=Path, default=ROOT / "services/tracker/data/learned_detector.onnx",
                    help="the first stage (train_learned.py's ONNX)")
    ap.add_argument("--out", type=Path, default=ROOT / "services/tracker/data/learned_second.onnx")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--proposal-threshold", type=float, default=0.15,
                    help="first-stage heatmap value a proposal needs (the detector's proposal threshold)")
    ap.add_argument("--widths", default="16,32,48", help="channels of the three stages")
    ap.add_argument("--regress", action="store_true", help="also learn to refine the proposed box")
    ap.add_argument("--true-jitter", type=float, default=0.12,
                    help="spread of the true boxes' centre shift (relative to their size; log sizes 1.25 times it)")
    ap.add_argument("--init", type=Path, default=None, help="start from these weights (.pt of an earlier run)")
    ap.add_argument("--proposals-cache", type=Path, default=None,
                    help="JSON of the first stage's proposals: read if it exists, else written (same first stage and crops)")
    a = ap.parse_args(argv)
    info = train(a.train, a.first, a.out, a.steps, a.seed, a.batch, a.lr, a.threads, a.proposal_threshold,
                 tuple(int(w) for w in a.widths.split(",")), regress=a.regress, true_jitter=a.true_jitter,
                 init=a.init, cache=a.proposals_cache)
    info["train"] = [str(p) for p in a.train]
    a.out.with_suffix(".train.json").write_text(json.dumps(info, indent=2) + "\n")
    print(json.dumps(info, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
