"""Keep the first N stages of a trained OpenCV cascade (XML written by ``opencv_traincascade``).

``opencv_traincascade`` trains stage by stage, so a cascade's first N stages are
what a run with ``-numStages N`` gives: fewer stages find more targets and more
clutter (for a verifier to sort out), at no training cost.

Usage::

    python services/tracker/training/truncate_cascade.py IN.xml N OUT.xml
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from services.tracker.detector import truncate_cascade_xml as truncate  # noqa: E402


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
