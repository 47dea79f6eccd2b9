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


def test_tables_of_the_real_evaluator_output(tmp_path):
    """Differential: whatever vsrd.evaluation writes, every AP it reports is on the page."""
    import numpy as np

    from vsrd.data.kitti_labels import kitti_object_from_box, write_kitti_labels
    from vsrd.evaluation import evaluate_directories

    for frame in range(3):
        centre = np.array([1.0 + frame, 0.8, 15.0])
        truth = kitti_object_from_box(centre, np.array([4.0, 1.5, 1.8]), 0.2, (100, 100, 160, 150))
        guess = kitti_object_from_box(centre + [0.3, 0.0, 0.8], np.array([4.0, 1.5, 1.8]), 0.25,
                                      (102, 101, 158, 149), score=0.9)
        write_kitti_labels(tmp_path / "gt" / "seq" / f"{frame:010d}.txt", [truth])
        write_kitti_labels(tmp_path / "pred" / "seq" / f"{frame:010d}.txt", [guess])
    results = evaluate_directories(tmp_path / "gt", tmp_path / "pred")
    tables = evaluation_tables(results)
    shown = 0
    for recall_set, per_metric in results["Car"].items():
        assert f"Car {recall_set}" in tables
        for per_overlap in per_metric.values():
            for per_difficulty in per_overlap.values():
                for value in per_difficulty.values():
                    assert ("n/a" if value is None else f"{value:.2f}") in tables
                    shown += 1
    assert shown >= 2 * 3 * 2 and "None" not in tables
