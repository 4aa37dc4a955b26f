"""A small document model rendered both to Markdown and to self-contained HTML.

Blocks: headings, paragraphs, tables (pandas DataFrames), figures (PNG files beside the report)
and notes for sections whose inputs are missing, which name the command that makes them.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field

import pandas as pd


@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Paragraph:
    text: str


@dataclass
class Table:
    frame: pd.DataFrame
    caption: str
    digits: int = 4


@dataclass
class Figure:
    file: str
    """File name relative to the report folder."""
    caption: str


@dataclass
class Missing:
    what: str
    command: str


Block = Heading | Paragraph | Table | Figure | Missing


@dataclass
class Document:
    title: str
    blocks: list[Block] = field(default_factory=list)

    def add(self, *blocks: Block) -> None:
        self.blocks.extend(blocks)


def _cell(value, digits: int) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.{digits}f}"
    return str(value)


def to_markdown(document: Document) -> str:
    lines = [f"# {document.title}", ""]
    for block in document.blocks:
        if isinstance(block, Heading):
            lines += ["#" * block.level + f" {block.text}", ""]
        elif isinstance(block, Paragraph):
            lines += [block.text, ""]
        elif isinstance(block, Table):
            frame = block.frame
            lines += [f"*{block.caption}*", "", "| " + " | ".join(map(str, frame.columns)) + " |",
                      "|" + "|".join("---" for _ in frame.columns) + "|"]
            lines += ["| " + " | ".join(_cell(v, block.digits) for v in row) + " |" for row in frame.itertuples(index=False)]
            lines.append("")
        elif isinstance(block, Figure):
            lines += [f"![{block.caption}]({block.file})", "", f"*{block.caption}*", ""]
        elif isinstance(block, Missing):
            lines += [f"> **Missing:** {block.what}. Run `{block.command}` to make it.", ""]
    return "\n".join(lines)


_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 980px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th { background: #f0f0f0; } td:first-child, th:first-child { text-align: left; }
caption { caption-side: top; font-style: italic; text-align: left; padding-bottom: 4px; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-style: italic; font-size: 0.9em; }
.missing { background: #fff4e5; border-left: 4px solid #f0a030; padding: 0.5em 1em; }
"""


def to_html(document: Document) -> str:
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(document.title)}</title>",
             f"<style>{_STYLE}</style></head><body><h1>{html.escape(document.title)}</h1>"]
    for block in document.blocks:
        if isinstance(block, Heading):
            parts.append(f"<h{block.level}>{html.escape(block.text)}</h{block.level}>")
        elif isinstance(block, Paragraph):
            parts.append(f"<p>{html.escape(block.text)}</p>")
        elif isinstance(block, Table):
            header = "".join(f"<th>{html.escape(str(c))}</th>" for c in block.frame.columns)
            rows = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(v, block.digits))}</td>" for v in row) + "</tr>"
                           for row in block.frame.itertuples(index=False))
            parts.append(f"<table><caption>{html.escape(block.caption)}</caption><tr>{header}</tr>{rows}</table>")
        elif isinstance(block, Figure):
            parts.append(f"<figure><img src='{html.escape(block.file)}' alt='{html.escape(block.caption)}'>"
                         f"<figcaption>{html.escape(block.caption)}</figcaption></figure>")
        elif isinstance(block, Missing):
            parts.append(f"<p class='missing'><b>Missing:</b> {html.escape(block.what)}. "
                         f"Run <code>{html.escape(block.command)}</code> to make it.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)
