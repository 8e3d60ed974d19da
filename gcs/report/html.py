"""One self-contained HTML page for a report: figures embedded as base64 PNG, tables inline,
no external files, scripts or fonts, so it can be mailed or attached to a CI run as is."""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
.bad { color: #b00; font-weight: bold; } .note { color: #555; font-size: 0.9em; }
"""


@dataclass
class Table:
    """A caption, column headers and rows of already formatted cells."""

    caption: str
    headers: list[str]
    rows: list[list[str]]


@dataclass
class Section:
    """One method's results (or the comparison): notes, tables, then figures."""

    title: str
    anchor: str
    notes: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str, bytes]] = field(default_factory=list)  # (id, caption, png)


def fmt(value: Any, digits: int = 2) -> str:
    """Cell text: fixed decimals for numbers, yes/no for booleans, an en dash for missing."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "–" if value != value else f"{value:.{digits}f}"
    return str(value)


def _table(t: Table) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in t.headers)
    body = []
    for row in t.rows:
        cells = []
        for cell in row:
            numeric = cell.replace(".", "", 1).replace("-", "", 1).replace("–", "").isdigit()
            cls = "" if numeric or cell in ("–", "yes") else ' class="text"'
            if cell == "no":
                cls = ' class="bad"'
            cells.append(f"<td{cls}>{html.escape(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f"<table><caption>{html.escape(t.caption)}</caption>"
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    )


def render(title: str, sections: Sequence[Section], meta: Mapping[str, str]) -> str:
    """The whole page as a string."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if meta:
        parts.append('<p class="note">')
        parts.append("<br>".join(f"{html.escape(k)}: {html.escape(v)}" for k, v in meta.items()))
        parts.append("</p>")
    parts.append("<ul>")
    parts.extend(
        f'<li><a href="#{html.escape(s.anchor)}">{html.escape(s.title)}</a></li>' for s in sections
    )
    parts.append("</ul>")
    for s in sections:
        parts.append(f'<section id="{html.escape(s.anchor)}"><h2>{html.escape(s.title)}</h2>')
        parts.extend(f'<p class="note">{html.escape(n)}</p>' for n in s.notes)
        parts.extend(_table(t) for t in s.tables)
        for fig_id, caption, png in s.figures:
            data = base64.b64encode(png).decode("ascii")
            parts.append(
                f'<figure id="{html.escape(fig_id)}">'
                f'<img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>"
            )
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts)
