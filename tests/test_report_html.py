"""The static page: evaluation tables, sections, and links only to files that exist."""

import pytest

from vsrd.report.html import Picture, Section, evaluation_tables, referenced_files, report_page, write_page

EVALUATION = {
    "Car": {
        "AP40": {
            "3d": {"0.7": {"easy": 12.345, "moderate": 10.0, "hard": 9.5}, "0.5": {"easy": 40.0, "moderate": 30.0, "hard": 29.0}},
            "bev": {"0.7": {"easy": 20.0, "moderate": 18.0, "hard": 17.0}},
        },
        "AP11": {"2d": {"0.7": {"easy": 90.0, "moderate": 85.0, "hard": 80.0}}},
        "subsets": {"confidence>=0.8": 3},
    },
    "frames": 12,
    "gt": 30,
    "predictions": 28,
}


def test_evaluation_tables_show_every_number_and_the_counts():
    tables = evaluation_tables(EVALUATION)
    for text in ("Car AP40", "Car AP11", "12.35", "29.00", "90.00", "<th>easy</th>", "<th>hard</th>", ">frames<", ">28<"):
        assert text in tables, text
    assert tables.index("Car AP40") < tables.index("Car AP11")
    assert tables.index(">3d<") < tables.index(">bev<")
    assert "confidence&gt;=0.8" in tables  # unknown parts shown as escaped JSON


def test_unexpected_evaluation_shapes_fall_back_to_json():
    tables = evaluation_tables({"Car": {"mAP": 0.5}, "note": "<b>"})
    assert "<pre>" in tables and "&lt;b&gt;" in tables


def test_page_links_sections_and_escapes_text(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "a b.png").write_bytes(b"png")
    section = Section("frame-1", "Target <1>", [("steps", "10")], [Picture("images/a b.png", "x & y")], ["oops"])
    page = report_page("title", [("sequence", "s")], [section], EVALUATION)
    assert 'href="#frame-1"' in page and 'id="frame-1"' in page
    assert "Target &lt;1&gt;" in page and "x &amp; y" in page
    assert referenced_files(page) == ["images/a b.png", "images/a b.png"]
    path = write_page(tmp_path / "index.html", page)
    assert path.read_text() == page


def test_a_page_with_a_missing_picture_is_refused(tmp_path):
    page = report_page("t", [], [Section("a", "a", pictures=[Picture("images/none.png", "none")])])
    with pytest.raises(FileNotFoundError, match="none.png"):
        write_page(tmp_path / "index.html", page)
    assert not (tmp_path / "index.html").exists()
