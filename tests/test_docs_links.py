"""Every relative link in the README, BENCHMARKS and the results index points at a file in the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "BENCHMARKS.md", "docs/results/README.md", "examples/README.md"]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def relative_links(text: str) -> list[str]:
    """Targets of Markdown links and images that are not URLs or in-page anchors."""
    targets = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        targets.append(target.split("#", 1)[0])
    return targets


def test_the_link_pattern_finds_links_and_skips_urls():
    text = 'see [a](docs/x.md), ![fig](f.png "t"), [web](https://x.org), [here](#top), [b](y.md#sec)'
    assert relative_links(text) == ["docs/x.md", "f.png", "y.md"]


@pytest.mark.parametrize("doc", DOCS)
def test_every_relative_link_resolves(doc):
    path = ROOT / doc
    assert path.exists(), f"{doc} is missing"
    links = relative_links(path.read_text())
    missing = [t for t in links if not (path.parent / t).exists()]
    assert not missing, f"{doc} links to files that do not exist: {missing}"


def test_the_readme_and_benchmarks_cite_committed_reports():
    """The headline documents point at the evidence: at least one report under docs/results/."""
    for doc in ("README.md", "BENCHMARKS.md"):
        links = relative_links((ROOT / doc).read_text())
        assert any(t.startswith("docs/results/") and not t.endswith("/") for t in links), doc
