"""Documentation that ships with the repository: links resolve, conventions match the code."""

from __future__ import annotations

import re
from pathlib import Path

from codegen import BASE_NAMES, PARAM_NAMES, REACTION_NAMES

REPO = Path(__file__).resolve().parents[1]
CONVENTIONS = REPO / "docs" / "model_conventions.md"


def test_readme_links_point_inside_the_repository():
    text = (REPO / "README.md").read_text()
    links = [m for m in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
             if not m.startswith(("http://", "https://"))]
    assert "docs/model_conventions.md" in links
    for link in links:
        assert (REPO / link).resolve().is_relative_to(REPO), link
        assert (REPO / link).exists(), link


def test_the_source_distribution_includes_the_docs():
    manifest = (REPO / "MANIFEST.in").read_text().splitlines()
    assert "recursive-include docs *.md" in manifest


def test_conventions_list_the_vectors_in_the_code_order():
    text = CONVENTIONS.read_text()
    # base motion: the table rows name the entries in order, three per row
    rows = re.findall(r"^\| \d+-\d+ \| `([^`]+)` \|", text, re.M)
    assert [n.strip() for row in rows for n in row.split(",")] == list(BASE_NAMES)
    reactions = re.search(r"```\n\[(F_am_x[^\]]+)\]\n```", text)
    assert reactions is not None
    assert [n.strip() for n in reactions.group(1).split(",")] == list(REACTION_NAMES)
    assert f"its {len(PARAM_NAMES)}-entry vector" in text
    assert "R_ob = Rz(psi) Ry(theta) Rx(phi)" in text
