"""Keep the first N stages of a trained OpenCV cascade (XML written by ``opencv_traincascade``).

``opencv_traincascade`` trains stage by stage, so a cascade's first N stages are
what a run with ``-numStages N`` gives: fewer stages find more targets and more
clutter (for a verifier to sort out), at no training cost.

Usage::

    python services/tracker/training/truncate_cascade.py IN.xml N OUT.xml
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

STAGE_NUM = re.compile(r"<stageNum>\s*(\d+)\s*</stageNum>")


def truncate(text: str, n: int) -> str:
    """The cascade XML ``text`` with only its first ``n`` stages (ValueError naming what is wrong)."""
    m = STAGE_NUM.search(text)
    if m is None:
        raise ValueError("no <stageNum>: not a cascade written by opencv_traincascade")
    total = int(m.group(1))
    if not 1 <= n <= total:
        raise ValueError(f"n={n} must be in 1..{total} (the cascade's stages)")
    for k in range(total):
        if f"<!-- stage {k} -->" not in text:
            raise ValueError(f"stage {k} has no '<!-- stage {k} -->' marker: cannot cut the stages safely")
    if n < total:
        start = text.index(f"<!-- stage {n} -->")
        end = text.index("</stages>", start)
        text = text[:start] + text[end:]
    return text[:m.start()] + f"<stageNum>{n}</stageNum>" + text[m.end():]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("n", type=int, help="stages to keep")
    ap.add_argument("dest", type=Path)
    a = ap.parse_args(argv)
    try:
        out = truncate(a.src.read_text(), a.n)
    except (OSError, ValueError) as exc:
        print(f"truncate_cascade: {a.src}: {exc}", file=sys.stderr)
        return 2
    a.dest.parent.mkdir(parents=True, exist_ok=True)
    a.dest.write_text(out)
    import cv2  # check that OpenCV reads it back

    if cv2.CascadeClassifier(str(a.dest)).empty():
        print(f"truncate_cascade: OpenCV cannot load {a.dest}", file=sys.stderr)
        return 1
    print(f"{a.dest}: first {a.n} stages of {a.src}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
