"""Every relative link in docs/ and the READMEs resolves: the file exists and, with an anchor,
the target page has a heading of that GitHub slug. docs/architecture.md's PNG is the rendering
of its Mermaid block as it is now."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = sorted([ROOT / "README.md", ROOT / "deploy" / "README.md",
                *(ROOT / "docs").rglob("*.md")])

_FENCE = re.compile(r"^(```|~~~)")
_CODE = re.compile(r"`[^`]*`")
#: [text](target) and ![alt](target); the target up to the first space or ")".
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fenced = [], False
    for i, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append((i, line))
    return out


def _paragraphs(text: str) -> list[tuple[int, str]]:
    """(first line number, text) of each paragraph outside fenced code: the unit a link or a
    code span may run over several lines in."""
    out: list[tuple[int, str]] = []
    first, prev, lines = 0, -1, []
    for i, line in _prose_lines(text):
        if line.strip() and i == prev + 1 and lines:
            lines.append(line)
        else:
            if lines:
                out.append((first, "\n".join(lines)))
            first, lines = i, ([line] if line.strip() else [])
        prev = i
    if lines:
        out.append((first, "\n".join(lines)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: the rendered text (links and code marks dropped),
    lower case, every character but letters, digits, ``_``, ``-`` and spaces removed, spaces
    turned into ``-``."""
    text = re.sub(r"!?\[((?:[^\[\]]|\[[^\]]*\])*)\]\([^)]*\)", r"\1", heading)
    text = text.replace("`", "").replace("*", "")
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading anchor of ``page``, repeated headings numbered as GitHub does."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for _, line in _prose_lines(page.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(page: Path) -> list[tuple[int, str]]:
    """(line, target) of every relative link of ``page`` outside code, a link or a code span
    over a line break included (a code span leaves its line breaks, so the lines still count)."""
    out = []
    for first, para in _paragraphs(page.read_text(encoding="utf-8")):
        prose = _CODE.sub(lambda m: "\n" * m.group().count("\n"), para)
        for m in _LINK.finditer(prose):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            out.append((first + prose.count("\n", 0, m.start()), target))
    return out


def test_slugs_follow_github() -> None:
    assert slug("Figures at `0ad5148` (before the changes above)") == \
        "figures-at-0ad5148-before-the-changes-above"
    assert slug("Session 4: what widens the barrier margin (`controller.margin_source`)") == \
        "session-4-what-widens-the-barrier-margin-controllermargin_source"
    assert slug("Targets (first, at `0ad5148`; the final ones are [below](#targets-final))") == \
        "targets-first-at-0ad5148-the-final-ones-are-below"


def test_a_broken_link_is_found(tmp_path: Path) -> None:
    (tmp_path / "a.md").write_text("# Top\n\n[ok](#top) [bad](#nowhere) [gone](b.md)\n"
                                   "```\n[in code](c.md)\n```\n`[inline](d.md)`\n"
                                   "a link [split over\ntwo lines](e.md), `code over\n"
                                   "two lines` then [after](#missing) and `x`\n")
    assert _broken(tmp_path / "a.md") == ["a.md:3: #nowhere (no such heading)",
                                          "a.md:3: b.md (no such file)",
                                          "a.md:8: e.md (no such file)",
                                          "a.md:10: #missing (no such heading)"]


def _broken(page: Path) -> list[str]:
    bad = []
    for line, target in links(page):
        path, _, anchor = target.partition("#")
        dest = page if not path else (page.parent / path).resolve()
        where = f"{page.relative_to(ROOT) if page.is_relative_to(ROOT) else page.name}:{line}"
        if not dest.exists():
            bad.append(f"{where}: {target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{where}: {target} (no such heading)")
    return bad


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    assert _broken(page) == []


def test_the_architecture_png_is_the_mermaid_block() -> None:
    doc = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = re.search(r"^```mermaid\n(.*?)^```$", doc, re.S | re.M)
    assert block is not None
    stated = re.search(r"rendered from the block with sha256 ([0-9a-f]{64})", doc)
    assert stated is not None
    assert hashlib.sha256(block.group(1).encode()).hexdigest() == stated.group(1), (
        "the Mermaid block changed: regenerate docs/img/architecture.png and the hash "
        "(docs/architecture.md says how)")
    assert (ROOT / "docs" / "img" / "architecture.png").stat().st_size > 10_000
