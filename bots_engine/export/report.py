"""Self-contained HTML reports: headed sections of text, plotly figures and tables in one file that opens offline.

Plotly's JavaScript is embedded once (no network needed); numbers in tables are formatted by
the caller. Used by the dashboard's Compare export and by ``bots report`` for a sweep.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field

import pandas as pd
import plotly.graph_objects as go

from ..provenance import versions

_STYLE = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1200px;
       color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.7em; } h2 { font-size: 1.3em; margin-top: 2em; border-bottom: 1px solid #ddd; }
table.data { border-collapse: collapse; font-size: 0.9em; margin: 1em 0; }
table.data th, table.data td { border: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: top; }
table.data th { background: #f5f5f5; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
.note { color: #555; font-size: 0.9em; }
.scroll { overflow-x: auto; max-width: 100%; }
"""


@dataclass
class Section:
    """One headed part of a report; ``text`` is plain text (escaped), paragraphs separated by blank lines."""

    heading: str
    text: str = ""
    figures: list[go.Figure] = field(default_factory=list)
    tables: list[pd.DataFrame] = field(default_factory=list)
    code: str | None = None  # preformatted text (a config, a command)
    html: str | None = None  # HTML made (and escaped) by this package, e.g. :func:`.protocol.markdown_html`


def _text(text: str) -> str:
    """Text for an element's content: <, > and & escaped (quotes need no escaping outside attributes)."""
    return html.escape(text, quote=False)


def _paragraphs(text: str) -> str:
    return "".join(f"<p>{_text(p.strip())}</p>" for p in text.split("\n\n") if p.strip())


def html_report(title: str, sections: list[Section], subtitle: str = "", with_versions: bool = True) -> str:
    """The whole report as one HTML document (plotly.js embedded once)."""
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_text(title)}</title>"
             f"<style>{_STYLE}</style></head><body><h1>{_text(title)}</h1>"]
    if subtitle:
        parts.append(f"<p class='note'>{_text(subtitle)}</p>")
    js_done = False
    all_sections = list(sections)
    if with_versions:
        all_sections.append(Section("Versions", "The software that computed these numbers.",
                                    tables=[pd.DataFrame(sorted(versions().items()), columns=["package", "version"])]))
    for sec in all_sections:
        parts.append(f"<h2>{_text(sec.heading)}</h2>{_paragraphs(sec.text)}")
        if sec.html:
            parts.append(f"<div class='summary'>{sec.html}</div>")
        for table in sec.tables:
            parts.append("<div class='scroll'>" + table.to_html(index=False, classes="data", border=0, na_rep="",
                                                               escape=True) + "</div>")
        for fig in sec.figures:
            parts.append(fig.to_html(full_html=False, include_plotlyjs=not js_done, config={"displaylogo": False}))
            js_done = True
        if sec.code:
            parts.append(f"<pre>{_text(sec.code)}</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)
