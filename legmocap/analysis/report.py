"""A self-contained HTML report: sections of text, tables and base64-embedded PNG images.

Pure string building (no files): the pipeline writes the page and the PNGs beside it.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Section",
    "image_html",
    "table_html",
    "mapping_table_html",
    "flatten",
    "render_html",
]

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1250px; color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.6em; border-bottom: 2px solid #1f5fbf; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; color: #1f3f7f; }
h3 { font-size: 1.05em; margin-top: 1.2em; }
table { border-collapse: collapse; margin: .6em 0 1em; font-size: .92em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #eef2f8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; height: auto; border: 1px solid #ddd; margin: .4em 0; }
p.note { color: #555; font-size: .92em; }
code { background: #f3f3f3; padding: 0 .2em; }
"""


@dataclass(frozen=True)
class Section:
    """A heading and its HTML body (already escaped / built with the helpers here)."""

    title: str
    body: str
    level: int = 2
    children: tuple[Section, ...] = field(default=())


def image_html(png: bytes, alt: str, caption: str = "") -> str:
    """An ``<img>`` with the PNG embedded as a base64 data URI (and an optional caption)."""
    data = base64.b64encode(png).decode("ascii")
    img = f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt, quote=True)}">'
    if caption:
        return f"<figure>{img}<figcaption>{html.escape(caption)}</figcaption></figure>"
    return img


def _cell(v: Any, exact: bool = False) -> tuple[str, bool]:
    if isinstance(v, bool) or v is None:
        return html.escape(str(v)), False
    if isinstance(v, int):
        return str(v), True
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–", True
        if exact:
            return repr(v), True
        return f"{v:.4g}" if abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-3) else f"{v:.3f}", True
    return html.escape(str(v)), False


def table_html(header: Sequence[str], rows: Sequence[Sequence[Any]], *, exact: bool = False) -> str:
    """A table; numbers are right-aligned, floats shown with 3 decimals (or 4 digits), or
    in full with ``exact`` (configuration values)."""
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>"]
    for row in rows:
        cells = []
        for v in row:
            text, num = _cell(v, exact)
            cells.append(f'<td class="num">{text}</td>' if num else f"<td>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested mappings -> (dotted key, value) pairs; lists are shown as JSON."""
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.extend(flatten(v, key))
        elif isinstance(v, list | tuple):
            out.append((key, json.dumps(list(v), default=str)))
        else:
            out.append((key, v))
    return out


def mapping_table_html(d: Mapping[str, Any], key_title: str = "key") -> str:
    """A two-column table of a nested mapping (configuration, provenance)."""
    rows = flatten(d)
    if not rows:
        return '<p class="note">(empty)</p>'
    return table_html([key_title, "value"], rows, exact=True)


def _section_html(s: Section) -> str:
    level = min(max(s.level, 2), 6)
    parts = [f"<h{level}>{html.escape(s.title)}</h{level}>", s.body]
    parts += [_section_html(c) for c in s.children]
    return "\n".join(parts)


def render_html(title: str, sections: Sequence[Section], intro: str = "") -> str:
    """The whole page: one file, no external resources."""
    body = "\n".join(_section_html(s) for s in sections)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n{intro}\n{body}\n</body>\n</html>\n"
    )
