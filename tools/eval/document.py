"""The report as one document model: blocks (headings, paragraphs, lists, tables, figures) built once,
rendered to Markdown and to HTML by one function each (so the two formats show the same content)."""

from __future__ import annotations

import html
import re
from dataclasses import dataclass, field


@dataclass
class Table:
    key: str
    title: str
    header: list[str]
    rows: list[list[str]]
    row_keys: list[str]


@dataclass
class Image:
    src: str  # relative to the report folder
    alt: str
    width: int | None = None  # HTML only


@dataclass
class Figure:
    caption: str
    images: list[Image]


@dataclass
class Block:
    """One piece of the report: a heading, a paragraph, a bullet list, a table or a group of figures."""

    kind: str  # "h2", "h3", "p", "list", "table", "figures"
    text: str = ""
    items: list[str] = field(default_factory=list)
    table: Table | None = None
    figures: list[Figure] = field(default_factory=list)


def markdown_table(t: Table) -> str:
    lines = ["| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in t.rows]
    return "\n".join(lines)


def _html_table(t: Table) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in t.header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in t.rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _html_inline(text: str) -> str:
    """Escape, then the two Markdown marks the report uses: **bold** and `code`."""
    out = html.escape(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def render_markdown(title: str, blocks: list[Block]) -> str:
    md = [f"# {title}", ""]
    for b in blocks:
        if b.kind in ("h2", "h3"):
            md += [f"{'#' * int(b.kind[1])} {b.text}", ""]
        elif b.kind == "p":
            md += [b.text, ""]
        elif b.kind == "list":
            md += [*[f"- {i}" for i in b.items], ""]
        elif b.kind == "table":
            md += [markdown_table(b.table), ""]
        elif b.kind == "figures":
            md += [*[(f"{f.caption}: " if f.caption and f.images else f.caption)
                     + " ".join(f"![{i.alt}]({i.src})" for i in f.images) + "  " for f in b.figures], ""]
    return "\n".join(md)


def render_html(title: str, blocks: list[Block]) -> str:
    h = ["<!doctype html><html><head><meta charset='utf-8'>"
         f"<title>{html.escape(title)}</title><style>"
         "body{font-family:sans-serif;max-width:1400px;margin:auto}table{border-collapse:collapse;font-size:13px}"
         "td,th{border:1px solid #ccc;padding:2px 6px}th{background:#eee}img{vertical-align:middle}"
         ".row{display:flex;gap:12px;align-items:center;flex-wrap:wrap}</style></head><body>",
         f"<h1>{html.escape(title)}</h1>"]
    for b in blocks:
        if b.kind in ("h2", "h3"):
            h.append(f"<{b.kind}>{html.escape(b.text)}</{b.kind}>")
        elif b.kind == "p":
            h.append(f"<p>{_html_inline(b.text)}</p>")
        elif b.kind == "list":
            h += ["<ul>", *[f"<li>{_html_inline(i)}</li>" for i in b.items], "</ul>"]
        elif b.kind == "table":
            h.append(_html_table(b.table))
        elif b.kind == "figures":
            h.append("<div class='row'>")
            for f in b.figures:
                imgs = "".join(f"<img src='{html.escape(i.src)}' alt='{html.escape(i.alt)}'"
                               + (f" width={i.width}" if i.width else "") + ">" for i in f.images)
                h.append(f"<span>{html.escape(f.caption)}<br>{imgs}</span>" if f.caption else imgs)
            h.append("</div>")
    h.append("</body></html>")
    return "\n".join(h)


