"""The README's figures: each one is a real PNG, small enough for a clone, and none is orphaned.

Issue 12 asks for one plot per forecast in the README; each is made by a benchmark script
(the command is next to the image). A plot that is committed but not linked, or a link to a
file that is not a PNG (a Git LFS pointer, a truncated write), would pass the link check
(``test_docs_links.py``) and still show nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Largest figure kept in the repository [bytes].
MAX_PNG_BYTES = 150_000
IMAGE = re.compile(r"!\[[^\]]*\]\(\s*([^)\s]+\.png)\s*\)")


def _images(doc: Path) -> list[str]:
    return IMAGE.findall(doc.read_text(encoding="utf-8"))


def test_the_readme_shows_the_planning_plots():
    shown = set(_images(README))
    for need in (
        "docs/energy-map.png",
        "docs/mass-estimate.png",
        "docs/departure-prior.png",
        "docs/context-departure.png",
        "docs/forecast-interval.png",
        "docs/planning-block.png",
        "docs/route-detour.png",
    ):
        assert need in shown, f"README.md does not show {need}"


@pytest.mark.parametrize("target", sorted(set(_images(README))))
def test_each_readme_image_is_a_small_png(target: str):
    path = ROOT / target
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{target} is not a PNG (a Git LFS pointer?)"
    assert len(data) < MAX_PNG_BYTES, (
        f"{target} has {len(data)} bytes; save it at dpi ~100 to keep it under {MAX_PNG_BYTES}"
    )


def test_every_plot_in_docs_is_shown_somewhere():
    docs = [README, *(ROOT / "docs").glob("*.md")]
    shown = {(d.parent / t).resolve() for d in docs for t in _images(d)}
    orphans = [p.name for p in sorted((ROOT / "docs").glob("*.png")) if p.resolve() not in shown]
    assert not orphans, f"docs/ holds plots no document shows: {orphans}"


def test_the_image_pattern_finds_images_only(tmp_path):
    # Guard against a pattern that finds nothing (every test above would then pass).
    doc = tmp_path / "x.md"
    doc.write_text("![a plot](docs/a.png) and [a link](docs/b.png) and ![pic](c.jpg)\n")
    assert _images(doc) == ["docs/a.png"]
