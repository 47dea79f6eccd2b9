"""The static HTML page of a sequence report: relative links only, no server, no scripts."""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Mapping
from typing import Any

from vsrd.data.kitti_labels import write_text_atomic

AP_KINDS: tuple[str, ...] = ("AP40", "AP11")
"""Average-precision variants an evaluation JSON may hold, in display order."""

METRICS: tuple[str, ...] = ("3d", "bev", "2d")
"""Overlap kinds of an evaluation JSON, in display order."""

PAGE_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1500px; }
h2 { border-top: 1px solid #ccc; padding-top: 0.6em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th { background: #f0f0f0; }
td.name, th.name { text-align: left; }
figure { margin: 0.6em 0; display: inline-block; vertical-align: top; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.note { color: #a33; }
nav a { margin-right: 0.6em; }
"""


@dataclass(frozen=True)
class Picture:
    """An image on the page.

    Attributes:
        path: file path relative to the page's folder (forward slashes).
        caption: text under the image.
    """

    path: str
    caption: str


@dataclass(frozen=True)
class Section:
    """One target's part of the page.

    Attributes:
        anchor: HTML id (for the table of contents).
        title: heading.
        facts: (name, value) rows of a small table.
        pictures: images in display order.
        notes: problems met while drawing (e.g. a missing image), shown in red.
    """

    anchor: str
    title: str
    facts: list[tuple[str, str]] = field(default_factory=list)
    pictures: list[Picture] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _escape(value: object) -> str:
    return html.escape(str(value), quote=True)


def _number(value: Any) -> str:
    """Two decimals for numbers; ``n/a`` for None (the evaluator's "AP undefined")."""
    if value is None:
        return "n/a"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return f"{value:.2f}"
    return _escape(value)


def facts_table(facts: list[tuple[str, str]]) -> str:
    rows = "".join(
        f'<tr><th class="name">{_escape(name)}</th><td class="name">{_escape(value)}</td></tr>'
        for name, value in facts
    )
    return f"<table>{rows}</table>" if rows else ""


def evaluation_tables(evaluation: Mapping[str, Any]) -> str:
    """HTML tables of an evaluation JSON.

    Expected shape (``vsrd evaluate --json``): ``{"<class>": {"AP40": {"3d": {"0.7": {"easy": ..,
    "moderate": .., "hard": ..}, ..}, "bev": .., "2d": ..}, "AP11": ..}, "frames": .., "gt": ..,
    "predictions": ..}``, AP in percent, None where undefined (shown as ``n/a``). One table per
    class and AP variant, a row per (metric, overlap), a column per difficulty. Scalars become a
    facts table; anything else is shown as JSON.
    """
    parts = []
    scalars = [(key, str(value)) for key, value in evaluation.items() if not isinstance(value, Mapping)]
    others = {}
    for class_name, per_class in evaluation.items():
        if not isinstance(per_class, Mapping):
            continue
        kinds = [kind for kind in AP_KINDS if isinstance(per_class.get(kind), Mapping)]
        if not kinds:
            others[class_name] = per_class
            continue
        for kind in kinds:
            parts.append(_ap_table(f"{class_name} {kind}", per_class[kind]))
        rest = {key: value for key, value in per_class.items() if key not in kinds}
        if rest:
            others[class_name] = rest
    parts.insert(0, facts_table(scalars))
    if others:
        parts.append(f"<pre>{_escape(json.dumps(others, indent=1, sort_keys=True))}</pre>")
    return "\n".join(part for part in parts if part)


def _ap_table(title: str, per_metric: Mapping[str, Any]) -> str:
    metrics = [m for m in METRICS if m in per_metric] + [m for m in per_metric if m not in METRICS]
    difficulties: list[str] = []
    rows = []
    for metric in metrics:
        per_overlap = per_metric[metric]
        if not isinstance(per_overlap, Mapping):
            continue
        for overlap, per_difficulty in per_overlap.items():
            if not isinstance(per_difficulty, Mapping):
                continue
            for difficulty in per_difficulty:
                if difficulty not in difficulties:
                    difficulties.append(difficulty)
            rows.append((metric, overlap, per_difficulty))
    header = "".join(f"<th>{_escape(d)}</th>" for d in difficulties)
    body = "".join(
        f'<tr><td class="name">{_escape(metric)}</td><td>{_escape(overlap)}</td>'
        + "".join(f"<td>{_number(values.get(d, '-'))}</td>" for d in difficulties)
        + "</tr>"
        for metric, overlap, values in rows
    )
    return (
        f"<h3>{_escape(title)} (percent)</h3><table><tr><th class=\"name\">metric</th><th>IoU</th>"
        f"{header}</tr>{body}</table>"
    )


def section_html(section: Section) -> str:
    pictures = "".join(
        f'<figure><a href="{_escape(p.path)}"><img src="{_escape(p.path)}" alt="{_escape(p.caption)}">'
        f"</a><figcaption>{_escape(p.caption)}</figcaption></figure>"
        for p in section.pictures
    )
    notes = "".join(f'<p class="note">{_escape(note)}</p>' for note in section.notes)
    return (
        f'<section id="{_escape(section.anchor)}"><h2>{_escape(section.title)}</h2>'
        f"{facts_table(section.facts)}{notes}{pictures}</section>"
    )


def report_page(
    title: str,
    summary: list[tuple[str, str]],
    sections: list[Section],
    evaluation: Mapping[str, Any] | None = None,
    legend: str = "",
) -> str:
    """The whole page: title, summary facts, evaluation tables, contents, one section per target."""
    contents = " ".join(
        f'<a href="#{_escape(s.anchor)}">{_escape(s.title)}</a>' for s in sections
    )
    evaluation_part = (
        f"<h2>Evaluation</h2>{evaluation_tables(evaluation)}" if evaluation is not None else ""
    )
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<title>{_escape(title)}</title><style>{PAGE_STYLE}</style></head><body>"
        f"<h1>{_escape(title)}</h1>{facts_table(summary)}"
        f"{f'<p>{_escape(legend)}</p>' if legend else ''}"
        f"{evaluation_part}<nav>{contents}</nav>"
        + "".join(section_html(s) for s in sections)
        + "</body></html>\n"
    )


_LINK = re.compile(r'(?:src|href)="([^"#][^"]*)"')


def referenced_files(page: str) -> list[str]:
    """Relative file links (``src`` and ``href``, anchors excluded) of a page, unescaped."""
    return [html.unescape(link) for link in _LINK.findall(page)]


def write_page(path: Path, page: str) -> Path:
    """Write the page atomically; refuse links to files that do not exist beside it."""
    missing = [link for link in referenced_files(page) if not (path.parent / link).is_file()]
    if missing:
        raise FileNotFoundError(f"{path}: the page links to missing files: {missing[:5]}")
    write_text_atomic(path, page)
    return path
