"""The documentation: a short README, links that resolve, no path outside the repository,
and docs/results.md exactly what docs/make_results.py makes of the records in docs/data/."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 150
DOC_PAGES = ("architecture", "search", "detection", "cooperation", "network", "deployment", "viewing", "ardupilot",
             "results")
# A default location a binary may be looked for in, beside the checkout (not a reference to read).
ALLOWED_OUTSIDE = ("../shared/ardupilot",)
LINK = re.compile(r"\]\(([^)\s]+)\)")
UP_PATH = re.compile(r"(?<![\w.])(?:\.\./)+[\w.\-/]*")


def _make_results():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "docs" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _anchors(md: Path) -> set[str]:
    """GitHub's heading anchors of a markdown file, and its explicit <a id> anchors."""
    text = md.read_text()
    out = set(re.findall(r'<a id="([^"]+)"></a>', text))
    in_code = False
    for line in text.splitlines():
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"[^\w\- ]", "", title).replace(" ", "-"))
    return out


SKIP_DIRS = {".git", ".venv", "build", "runs", "__pycache__", ".pytest_cache", ".hypothesis"}


def _tracked_text_files() -> list[Path]:
    """The repository's text files: git's list in a checkout, else every file outside build output."""
    if shutil.which("git") is not None and (ROOT / ".git").exists():
        names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                               check=True).stdout.decode().split("\0")
    else:  # an unpacked archive: walk it
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if not any(part in SKIP_DIRS or part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)]
    files = []
    for name in names:
        p = ROOT / name
        if not name or not p.is_file() or p.stat().st_size > 2_000_000:
            continue
        data = p.read_bytes()
        if b"\0" not in data[:8192]:
            files.append(p)
    return files


def _inside(path: Path) -> bool:
    path = path.resolve()
    return path == ROOT or ROOT in path.parents


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move design to docs/"


def test_readme_links_every_doc_page():
    text = (ROOT / "README.md").read_text()
    missing = [p for p in DOC_PAGES if f"docs/{p}.md" not in text]
    assert not missing, f"README.md does not link docs/{{{','.join(missing)}}}.md"


def test_markdown_links_resolve_inside_the_repository():
    bad = []
    for md in _markdown_files():
        for link in LINK.findall(md.read_text()):
            if re.match(r"[a-z][\w+.-]*:", link):  # http:, https:, mailto:
                continue
            path, _, frag = link.partition("#")
            target = (md.parent / path) if path else md
            if not _inside(target) or not target.exists():
                bad.append(f"{md.relative_to(ROOT)}: {link} (no such file in the repository)")
            elif frag and target.suffix == ".md" and frag not in _anchors(target):
                bad.append(f"{md.relative_to(ROOT)}: {link} (no such anchor)")
    assert not bad, "\n".join(bad)


def test_no_path_outside_the_repository():
    # The development machines' folders beside the repository (where the clone itself lives
    # differs from machine to machine, and /tmp/ is a fine path inside a container).
    outside_abs = ["/work/shared", "/work/.library"]
    bad = []
    for f in _tracked_text_files():
        rel = f.relative_to(ROOT)
        if rel == Path("tests/test_docs.py"):
            continue
        text = f.read_text(errors="replace")
        for i, line in enumerate(text.splitlines(), 1):
            for a in outside_abs:
                if a in line:
                    bad.append(f"{rel}:{i}: {a}")
            for m in UP_PATH.finditer(line):
                ref = m.group(0)
                if ref.startswith(ALLOWED_OUTSIDE):
                    continue
                if not _inside(f.parent / ref):
                    bad.append(f"{rel}:{i}: {ref}")
    assert not bad, "paths outside the repository:\n" + "\n".join(bad)


def test_results_md_is_generated_from_the_records():
    mr = _make_results()
    recs = mr.load_records()  # raises on a malformed record, naming its file
    assert recs, "no records in docs/data/"
    assert (ROOT / "docs" / "results.md").read_text() == mr.render(recs), \
        "docs/results.md is not what docs/data/ gives: run python docs/make_results.py"
    for key, r in recs.items():
        assert r["date"][:4].isdigit(), f"{key}: date {r['date']!r}"


def test_a_run_becomes_a_raw_record(tmp_path):
    mr = _make_results()
    run = tmp_path / "hover-20270101-000000"
    run.mkdir()
    (run / "metrics.json").write_text(
        '{"scenario": "hover", "scenario_path": "scenarios/hover.yaml", "end_reason": "completed",'
        ' "end_detail": "done", "sim_time_s": 61.5, "wall_time_s": 12.25, "rtf": 5.02, "uavs": 9,'
        ' "barrier": {"ticks": 3075, "tick_wall_ms_p50": 3.9, "tick_wall_ms_p99": 8.1}, "lost": {},'
        ' "state_digest": "abc"}')
    key, rec = mr.record_from_run(run, "make run SCENARIO=scenarios/hover.yaml")
    assert key.startswith("run-hover-") and rec["source"] == "raw"
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / f"{key}.json").write_text(__import__("json").dumps(rec))
    text = mr.render(mr.load_records(tmp_path / "data"))
    assert "| RTF | 5.02 |" in text and "raw output" in text and "make run SCENARIO=scenarios/hover.yaml" in text
