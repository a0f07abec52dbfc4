"""The documentation site builds with warnings as errors (as `make docs` does)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_docs_build_without_warnings(tmp_path: Path) -> None:
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_parser")
    pytest.importorskip("sphinx_rtd_theme")
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
    cmd += ["-d", str(tmp_path / "doctrees"), str(DOCS), str(tmp_path / "html")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-4000:]
    for page in ("index", "installation", "quickstart", "zoo", "modules/bdpi", "transfer", "environment"):
        assert (tmp_path / "html" / f"{page}.html").is_file(), page
    bdpi_page = (tmp_path / "html" / "modules" / "bdpi.html").read_text()
    # autodoc found the constructor's parameters
    assert "critic_alpha" in bdpi_page and "n_critic_iterations" in bdpi_page
    changelog = (tmp_path / "html" / "changelog.html").read_text()
    assert "Changelog" in changelog
