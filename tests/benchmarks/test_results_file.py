"""benchmarks/_results.py: a benchmark's section is replaced in place, the others are kept."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import _results  # noqa: E402


def test_section_replaced_in_place_and_others_kept(tmp_path: Path) -> None:
    md = tmp_path / "RESULTS.md"
    _results.write_section("readers", "old readers table", command="python benchmarks/readers.py", path=md)
    _results.write_section("viz", "viz table", command="python benchmarks/viz.py", path=md)
    _results.write_section("readers", "new readers table", command="python benchmarks/readers.py -x", path=md)
    text = md.read_text()
    assert text.startswith("# Benchmark results")
    assert "old readers table" not in text
    assert text.count("## readers") == 1 and text.count("## viz") == 1
    assert text.index("## readers") < text.index("new readers table") < text.index("## viz")
    assert "viz table" in text and "Command: `python benchmarks/readers.py -x`" in text
    assert "UTC on " in text and " cores, " in text


def test_section_names_match_whole_headings_only() -> None:
    text = "# T\n\n## ingest bulk\n\nA\n\n## ingest\n\nB\n\n### ingest\n\nC\n"
    out = _results.replace_section(text, "ingest", "## ingest\n\nNEW\n")
    assert "A" in out and "B" not in out and "NEW" in out
    assert out.index("## ingest bulk") < out.index("NEW")


def test_markdown_table_and_env_override(tmp_path: Path, monkeypatch) -> None:
    table = _results.markdown_table(["a", "b"], [[1, "x"], [2.5, "y"]])
    assert table.splitlines() == ["| a | b |", "| --- | --- |", "| 1 | x |", "| 2.5 | y |"]
    monkeypatch.setenv("IRDP_RESULTS_MD", str(tmp_path / "other.md"))
    assert _results.write_section("t", table, command="c") == tmp_path / "other.md"
    assert "| 2.5 | y |" in (tmp_path / "other.md").read_text()


def test_markdown_table_refuses_a_row_of_the_wrong_width() -> None:
    with pytest.raises(ValueError, match="3 cells for 2 columns"):
        _results.markdown_table(["a", "b"], [[1, 2, 3]])
