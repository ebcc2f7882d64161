"""The API reference (docs/api, Sphinx autodoc) builds with warnings as errors and
documents every public name of the toolkit and of the package."""

from __future__ import annotations

import html
import re
from pathlib import Path

import pytest
from sphinx.cmd.build import build_main

import mpcbench
import mpcbench.toolkit

SOURCE = Path(__file__).resolve().parents[1] / "docs" / "api"


def _documented(out: Path) -> set[str]:
    """The objects the built pages define (their ``id`` anchors)."""
    text = "".join(p.read_text(encoding="utf-8") for p in out.glob("*.html"))
    return {html.unescape(m) for m in re.findall(r'<dt class="sig[^"]*" id="([^"]+)"', text)}


@pytest.mark.filterwarnings("ignore:The mapping interface for autodoc options")  # Sphinx's own
def test_the_api_reference_builds_without_warnings_and_covers_the_public_names(tmp_path):
    out = tmp_path / "html"
    code = build_main(["-W", "--keep-going", "-q", "-b", "html", str(SOURCE), str(out),
                       "-d", str(tmp_path / "doctrees")])
    assert code == 0, "sphinx-build -W failed: see the warnings above"
    ids = _documented(out)
    short = {i.rsplit(".", 1)[-1] for i in ids}
    missing_toolkit = [n for n in mpcbench.toolkit.__all__ if n not in short]
    assert not missing_toolkit, missing_toolkit
    missing = [n for n in mpcbench.__all__ if n not in short]
    assert not missing, missing
