"""The report as blocks, written as Markdown and as one self-contained HTML page (base64 images,
inline CSS), so both hold the same content; text may hold `code` and **bold** marks."""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Heading:
    level: int
    text: str


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Code:
    text: str


@dataclass(frozen=True)
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass(frozen=True)
class Image:
    """A PNG at ``path`` relative to the report folder."""

    path: str
    caption: str


@dataclass
class Document:
    title: str
    blocks: list = field(default_factory=list)

    def add(self, *blocks) -> None:
        self.blocks.extend(blocks)


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(document: Document) -> str:
    lines = [f"# {document.title}", ""]
    for block in document.blocks:
        if isinstance(block, Heading):
            lines += ["#" * (block.level + 1) + " " + block.text, ""]
        elif isinstance(block, Paragraph):
            lines += [block.text, ""]
        elif isinstance(block, Code):
            lines += ["```", block.text, "```", ""]
        elif isinstance(block, Table):
            if block.caption:
                lines += [block.caption, ""]
            lines.append("| " + " | ".join(_md_cell(c) for c in block.header) + " |")
            lines.append("|" + "|".join("---" for _ in block.header) + "|")
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in block.rows]
            lines.append("")
        elif isinstance(block, Image):
            lines += [f"![{block.caption}]({block.path})", "", f"*{block.caption}*", ""]
        else:
            raise TypeError(f"unknown block {block!r}")
    return "\n".join(lines).rstrip() + "\n"


def _inline_html(text: str) -> str:
    escaped = html.escape(str(text), quote=False)
    escaped = re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", escaped)


STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.4}table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.9em}
th,td{border:1px solid #bbb;padding:0.25em 0.6em;text-align:left}th{background:#eee}
img{max-width:100%}figure{margin:1em 0}figcaption{font-style:italic;font-size:0.9em}
pre{background:#f4f4f4;padding:0.6em;overflow-x:auto}code{background:#f4f4f4}"""


def to_html(document: Document, root: Path) -> str:
    """The page; images are read from ``root / image.path`` and embedded."""
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(document.title)}</title>", f"<style>{STYLE}</style>",
             "</head><body>", f"<h1>{html.escape(document.title)}</h1>"]
    for block in document.blocks:
        if isinstance(block, Heading):
            level = min(block.level + 1, 6)
            parts.append(f"<h{level}>{_inline_html(block.text)}</h{level}>")
        elif isinstance(block, Paragraph):
            parts.append(f"<p>{_inline_html(block.text)}</p>")
        elif isinstance(block, Code):
            parts.append(f"<pre><code>{html.escape(block.text)}</code></pre>")
        elif isinstance(block, Table):
            if block.caption:
                parts.append(f"<p>{_inline_html(block.caption)}</p>")
            parts.append("<table><thead><tr>" + "".join(
                f"<th>{_inline_html(c)}</th>" for c in block.header) + "</tr></thead><tbody>")
            parts += ["<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>"
                      for row in block.rows]
            parts.append("</tbody></table>")
        elif isinstance(block, Image):
            data = base64.b64encode((root / block.path).read_bytes()).decode("ascii")
            caption = _inline_html(block.caption)
            parts.append(f'<figure><img src="data:image/png;base64,{data}" '
                         f'alt="{html.escape(block.caption)}"><figcaption>{caption}'
                         "</figcaption></figure>")
        else:
            raise TypeError(f"unknown block {block!r}")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
