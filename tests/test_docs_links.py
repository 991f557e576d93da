"""Every relative link in the README, the changelog and docs/ resolves inside the repository.

A user's clone has only the repository: a link to ``../shared/...`` or to a file that was
moved is a dead link for them (issue 9). Links to a heading (``file.md#section``) must name
a heading of that file, with GitHub's anchor rules. External ``http(s)://`` links are not
fetched.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted(
    [
        ROOT / "README.md",
        ROOT / "CHANGELOG.md",
        ROOT / "src" / "busenergy" / "data" / "LICENSES.md",
        ROOT / "tests" / "fixtures" / "public" / "ORIGIN.md",
        *(ROOT / "docs").glob("*.md"),
    ]
)

# [text](target) and ![alt](target); the target ends at the first space or ")".
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def _prose(text: str) -> str:
    """The text outside fenced code blocks and inline code."""
    out, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(out)


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file."""
    out = set()
    for line in _prose(path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
            out.add(slug)
    return out


def _links(path: Path) -> list[str]:
    return LINK.findall(_prose(path.read_text(encoding="utf-8")))


def test_the_documents_exist():
    names = {p.relative_to(ROOT).as_posix() for p in DOCS}
    for need in ("README.md", "docs/design.md", "docs/formats.md", "docs/development.md"):
        assert need in names
    assert all(p.is_file() for p in DOCS)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve_inside_the_repository(doc: Path):
    bad = []
    for target in _links(doc):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if ROOT not in dest.parents and dest != ROOT:
            bad.append(f"{target}: outside the repository")
        elif not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not bad, f"{doc.relative_to(ROOT)}: " + "; ".join(bad)


def test_no_document_sends_readers_to_the_shared_folder():
    for doc in DOCS:
        for target in _links(doc):
            assert "shared/" not in target, f"{doc.relative_to(ROOT)} links to {target}"


def test_the_checker_sees_a_dead_link(tmp_path):
    # Guard against a checker that can never fail.
    doc = tmp_path / "x.md"
    doc.write_text("See [a](missing.md), `[not](code.md)`.\n\n```\n[nor](fenced.md)\n```\n")
    assert _links(doc) == ["missing.md"]
    assert _anchors(ROOT / "docs" / "design.md") >= {"the-model", "outputs-and-checks"}
