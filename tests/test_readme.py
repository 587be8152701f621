"""The README stays a short front page: under 12,000 characters, its quickstart the two make targets, and
every document it links to present (the detail lives in docs/)."""

from __future__ import annotations

import os
import re

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README_LIMIT = 12_000  # characters


def _readme() -> str:
    with open(os.path.join(REPO, "README.md"), encoding="utf-8") as f:
        return f.read()


def test_the_readme_is_under_its_limit():
    assert len(_readme()) < README_LIMIT, f"README.md has {len(_readme())} characters: move detail to docs/"


def test_every_linked_document_exists():
    links = re.findall(r"\]\(([^)#]+)\)", _readme())
    assert links
    missing = [link for link in links if not link.startswith("http") and not os.path.exists(os.path.join(REPO, link))]
    assert missing == []


def test_the_quickstart_is_make_demo_then_make_test():
    quickstart = _readme().split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"^make (\w+)", quickstart, flags=re.M)
    assert commands == ["demo", "test"]
