"""The project stands on its own and describes what the software does now.

* No work history in the README, the docs, code comments or tests: no "session N", no commit
  hashes, no dated run logs (history is what ``git log`` is for; speed figures are written by
  ``make bench`` into docs/benchmarks.md, the one page allowed a date).
* No path outside the repository: nothing points to a reference folder beside it, and the
  rosbag2 fixtures the tests read live under tests/fixtures with their licence.
* The README stays a user's page (at most 12.5 KB), and every relative link in the README and
  docs/ reaches an existing file and, where it names one, an existing heading.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
GENERATED = {DOCS / "benchmarks.md"}  # written by bench/run_all.py: machine and date on purpose
FIXTURES = ROOT / "tests" / "fixtures" / "rosbag2"
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".xml", ".cfg", ".toml", ".txt", ".html"}
README_MAX_BYTES = 12_800

# a work session, not the word in general (a pytest fixture's scope="session" stays legitimate)
SESSION = re.compile(
    r"\bsessions?[\s-]*(?:\d+|[ivx]+\b)"
    r"|\b(?:this|that|last|previous|next|earlier|later|current|prior|past|one more) sessions?\b",
    re.IGNORECASE)
# a commit hash: 7-40 lower-case hex characters standing alone as a word, with a digit and a
# letter in it (plain numbers and words are not hashes); not a 0x constant or part of a longer token
HASH = re.compile(r"(?<![0-9A-Za-z_#.\-/])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![0-9A-Za-z_])")
DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")
# paths to the reference folder beside the repository (spelt in pieces so this file passes)
OUTSIDE = [re.compile(p) for p in (r"\.\./" + "shared", r"/work/" + "shared", "physics" + r"\.md",
                                   "DESIGN" + r"\.md", r"/\s*[\"']" + "shared" + r"[\"']")]


def _files(*roots: Path) -> list[Path]:
    out: list[Path] = []
    for root in roots:
        if root.is_file():
            out.append(root)
            continue
        for p in sorted(root.rglob("*")):
            if not p.is_file() or "__pycache__" in p.parts or FIXTURES in p.parents:
                continue
            if p.suffix in TEXT_SUFFIXES or p.name == "Makefile":
                out.append(p)
    return out


def _project_files() -> list[Path]:
    roots = [README, ROOT / "Makefile", DOCS, ROOT / "src", ROOT / "tests", ROOT / "bench"]
    return [p for p in _files(*[r for r in roots if r.exists()]) if p != Path(__file__).resolve()]


def _markdown() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))] if DOCS.is_dir() else [README]


def _python_prose(path: Path) -> str:
    """The comments and docstrings of a Python file (where history would be written)."""
    text = path.read_text()
    parts = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            parts.append(tok.string)
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                parts.append(doc)
    return "\n".join(parts)


def _hits(pattern: re.Pattern[str], text: str) -> list[str]:
    return [m.group(0) for m in pattern.finditer(text)]


def test_the_patterns_catch_history_and_spare_code():
    assert _hits(SESSION, "measured in session 9; this session's fix; Session-3 sweep")
    assert not _hits(SESSION, '@pytest.fixture(scope="session")  # one per test session')
    assert _hits(HASH, "final code e9d11d1: 371 passed; at 8dd4d54")
    assert not _hits(HASH, "0x1f2e3d4c, 1234567, deadbeef, RIHS01_1025ddc6b9552d19, #1f77b4aa, 1.2e9")
    assert _hits(OUTSIDE[0], "see ../" + "shared/physics" + ".md")


def test_no_work_sessions_anywhere():
    bad = [f"{p.relative_to(ROOT)}: {h}" for p in _project_files() for h in _hits(SESSION, p.read_text())]
    assert not bad, "history belongs in git log:\n" + "\n".join(bad)


def test_no_commit_hashes_in_prose():
    bad = []
    for p in _project_files():
        if p in GENERATED:
            continue
        if p.suffix == ".py":
            text = _python_prose(p)
        elif p.suffix == ".md":
            text = p.read_text()
        else:
            continue
        bad += [f"{p.relative_to(ROOT)}: {h}" for h in _hits(HASH, text)]
    assert not bad, "commit hashes in the docs or comments:\n" + "\n".join(bad)


def test_no_dated_runs_in_readme_and_docs():
    bad = [f"{p.relative_to(ROOT)}: {h}" for p in _markdown() if p not in GENERATED
           for h in _hits(DATE, p.read_text())]
    assert not bad, "dated runs (figures of speed belong to docs/benchmarks.md):\n" + "\n".join(bad)


TRACKER = re.compile(r"\b[Ii]ssue\s+#?\d+\b")


def test_no_tracker_issue_numbers():
    """The code and docs say what a thing does, not which tracker issue asked for it."""
    assert _hits(TRACKER, "as issue 16 asks") and not _hits(TRACKER, "a known issue with the DAQ")
    bad = [f"{p.relative_to(ROOT)}: {h}" for p in _project_files() for h in _hits(TRACKER, p.read_text())]
    assert not bad, bad


def test_nothing_points_outside_the_repository():
    bad = [f"{p.relative_to(ROOT)}: {h}" for p in _project_files() for pat in OUTSIDE
           for h in _hits(pat, p.read_text())]
    assert not bad, "the project must stand on its own; point to docs/ instead:\n" + "\n".join(bad)


def test_rosbag2_fixtures_live_in_the_repository_with_their_licence():
    assert "Apache License" in (FIXTURES / "LICENSE").read_text()
    assert "Apache" in (FIXTURES / "README.md").read_text()
    bags = sorted(p.parent for p in FIXTURES.rglob("metadata.yaml"))
    assert len(bags) >= 10 and (FIXTURES / "ros2bag/test/resources/empty_bag").is_dir()
    assert (FIXTURES / "rosbag2_tests/resources/empty_dir").is_dir()


def test_readme_is_a_short_users_page():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; depth goes to docs/"
    text = README.read_text()
    assert "make run" in text and "make test" in text


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _slugs(md: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    fence = False
    for line in md.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        if fence or not line.startswith("#"):
            continue
        title = line.lstrip("#").strip()
        slug = re.sub(r"[^\w\- ]", "", re.sub(r"`", "", title).lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        out.add(slug if n == 0 else f"{slug}-{n}")
        seen[slug] = n + 1
    return out


@pytest.mark.parametrize("md", _markdown(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_reach_existing_files_and_headings(md: Path):
    bad = []
    for target in LINK.findall(md.read_text()):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _slugs(dest):
            bad.append(f"{target}: no heading #{anchor} in {dest.name}")
        elif ROOT not in dest.parents and dest != ROOT:
            bad.append(f"{target}: outside the repository")
    assert not bad, f"{md.relative_to(ROOT)}:\n" + "\n".join(bad)
