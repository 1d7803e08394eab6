"""A small document model rendered twice: self-contained HTML and a Markdown summary.

Figures are embedded in the HTML as base64 PNG data URIs, so the file opens offline and
references nothing outside itself (links are ``#anchors`` inside it). The Markdown carries
the text and tables only. Every heading gets a unique anchor, so a verdict can link to its
evidence and :meth:`Document.contents` can list the sections.
"""

from __future__ import annotations

import base64
import html
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from matplotlib.figure import Figure

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 1em auto; color: #222; }
h1, h2, h3 { color: #123; } h1 { font-size: 1.6em; margin: 0.4em 0; }
table { border-collapse: collapse; margin: 0.6em 0; }
td, th { border: 1px solid #bbb; padding: 1px 7px; text-align: right; font-size: 0.88em; }
th { background: #eef; } td:first-child { text-align: left; }
figure { margin: 1em 0; } figcaption { font-size: 0.9em; color: #444; }
img { max-width: 100%; } .missing { color: #a33; } code { background: #f4f4f4; }
details { margin: 0.6em 0; } summary { cursor: pointer; color: #123; }
nav ul, ul.verdicts { margin: 0.3em 0; } nav li { list-style: none; }
"""


def slug(text: str) -> str:
    """An anchor id made of the words of ``text`` (lower case, hyphens)."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


@dataclass
class Document:
    title: str
    blocks: list[tuple[str, object]] = field(default_factory=list)
    anchors: set[str] = field(default_factory=set)

    def heading(self, text: str, level: int = 2, anchor: str | None = None) -> str:
        """Append a heading; returns its anchor (``anchor`` or a slug of ``text``, made
        unique with a numeric suffix)."""
        base = slug(anchor or text)
        name, k = base, 1
        while name in self.anchors:
            k += 1
            name = f"{base}-{k}"
        self.anchors.add(name)
        self.blocks.append(("heading", (level, text, name)))
        return name

    def anchors_since(self, index: int) -> list[str]:
        """Anchors of the headings appended after ``len(self.blocks)`` was ``index``."""
        return [v[2] for kind, v in self.blocks[index:] if kind == "heading"]  # type: ignore[index]

    def links(self, items: Sequence[tuple[str, str]], link_text: str = "evidence") -> None:
        """A list of lines, each ``(text, anchor)`` followed by a link to ``#anchor``."""
        self.blocks.append(("links", ([tuple(i) for i in items], link_text)))

    def details(self, summary: str, header: Sequence[str], rows: Sequence[Sequence[object]]
                ) -> None:
        """A table folded under ``summary`` in the HTML (``<details>``); plain in Markdown."""
        self.blocks.append(("details", (summary, list(header), [list(r) for r in rows])))

    def contents(self, max_level: int = 3) -> None:
        """A table of contents of every heading down to ``max_level``, wherever they are
        (it is filled in when the document is rendered)."""
        self.blocks.append(("contents", max_level))

    def insert(self, index: int, other: Document) -> None:
        """Put ``other``'s blocks at ``index`` (e.g. an overview written after the body)."""
        clash = self.anchors & set(other.anchors_since(0))
        if clash:
            raise ValueError(f"anchors used twice: {sorted(clash)}")
        self.blocks[index:index] = other.blocks
        self.anchors |= other.anchors

    def paragraph(self, text: str) -> None:
        self.blocks.append(("paragraph", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, fig: Figure, caption: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
        self.blocks.append(("figure", (base64.b64encode(buf.getvalue()).decode(), caption)))

    @property
    def n_figures(self) -> int:
        return sum(1 for kind, _ in self.blocks if kind == "figure")

    def to_html(self) -> str:
        out = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{html.escape(self.title)}</title><style>{_STYLE}</style></head><body>",
            f"<h1>{html.escape(self.title)}</h1>",
        ]
        for kind, value in self.blocks:
            if kind == "heading":
                level, text, name = value  # type: ignore[misc]
                out.append(f'<h{level} id="{name}">{html.escape(text)}</h{level}>')
            elif kind == "paragraph":
                out.append(f"<p>{html.escape(str(value))}</p>")
            elif kind == "table":
                header, rows = value  # type: ignore[misc]
                out.append(_html_table(header, rows))
            elif kind == "details":
                summary, header, rows = value  # type: ignore[misc]
                out.append(f"<details><summary>{html.escape(summary)}</summary>"
                           + _html_table(header, rows) + "</details>")
            elif kind == "links":
                items, link_text = value  # type: ignore[misc]
                out.append('<ul class="verdicts">' + "".join(
                    f'<li>{html.escape(text)} <a href="#{name}">({html.escape(link_text)})</a>'
                    "</li>" for text, name in items) + "</ul>")
            elif kind == "contents":
                out.append("<nav><ul>" + "".join(
                    f'<li style="margin-left:{(level - 2) * 1.5}em"><a href="#{name}">'
                    f"{html.escape(text)}</a></li>"
                    for level, text, name in self._headings(value)) + "</ul></nav>")  # type: ignore[arg-type]
            elif kind == "figure":
                data, caption = value  # type: ignore[misc]
                out.append(
                    f'<figure><img alt="{html.escape(caption)}" '
                    f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}'
                    "</figcaption></figure>"
                )
        out.append("</body></html>")
        return "\n".join(out) + "\n"

    def to_markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for kind, value in self.blocks:
            if kind == "heading":
                level, text, name = value  # type: ignore[misc]
                out += [f'<a id="{name}"></a>', "", "#" * level + " " + text, ""]
            elif kind == "paragraph":
                out += [str(value), ""]
            elif kind == "table":
                header, rows = value  # type: ignore[misc]
                out += [*_md_table(header, rows), ""]
            elif kind == "details":
                summary, header, rows = value  # type: ignore[misc]
                out += [f"**{summary}**", "", *_md_table(header, rows), ""]
            elif kind == "links":
                items, link_text = value  # type: ignore[misc]
                out += [f"- {text} [({link_text})](#{name})" for text, name in items]
                out.append("")
            elif kind == "contents":
                out += [f"{'  ' * (level - 2)}- [{text}](#{name})"
                        for level, text, name in self._headings(value)]  # type: ignore[arg-type]
                out.append("")
            elif kind == "figure":
                out += [f"*Figure (in report.html): {value[1]}*", ""]  # type: ignore[index]
        return "\n".join(out)

    def _headings(self, max_level: int) -> list[tuple[int, str, str]]:
        return [v for kind, v in self.blocks  # type: ignore[misc]
                if kind == "heading" and v[0] <= max_level]  # type: ignore[index]


def _html_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(_cell(c))}</td>" for c in row) + "</tr>")
    return "\n".join(out) + "</table>"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(_cell(c).replace("|", "/") for c in row) + " |"
                  for row in rows]


def _cell(value: object) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
