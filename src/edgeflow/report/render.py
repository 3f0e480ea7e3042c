"""Render a :class:`~edgeflow.report.model.Report` as Markdown (plots as PNG files beside it) and as
one self-contained HTML page (plots embedded as base64 PNG, no external assets)."""

from __future__ import annotations

import base64
import html
import re

from edgeflow.report.model import EMPTY, Cell, Plot, Report, Table


def _repro_hint(missing: list[str]) -> str:
    """``dvc repro a b`` for the missing stage outputs that are DVC stage names."""
    names = [m for m in missing if " " not in m]
    return f"dvc repro {' '.join(names)}" if names else "dvc repro"


def _md_text(s: str) -> str:
    """Text as Markdown shows it, never as HTML: what a report holds comes partly from outside the host
    (a device's host name), and Markdown viewers render raw HTML."""
    return str(s).replace("<", "&lt;").replace(">", "&gt;")


def _md_escape(s: str) -> str:
    return _md_text(s).replace("|", "\\|").replace("\n", " ")


def _md_url(url: str) -> str | None:
    """A link target that cannot end the link or carry a script: http(s) only, brackets encoded."""
    if not url.startswith(("http://", "https://")):
        return None
    for ch, enc in ((" ", "%20"), ("(", "%28"), (")", "%29"), ("<", "%3C"), (">", "%3E"), ("|", "%7C")):
        url = url.replace(ch, enc)
    return url


def _md_cell(c: Cell) -> str:
    t = _md_escape(c.text)
    url = _md_url(c.url) if c.url and c.text != EMPTY else None
    return f"[{t}]({url})" if url else t


def table_markdown(t: Table, heading: bool = True) -> str:
    lines = [f"### {_md_text(t.title)}", ""] if heading else []
    if t.missing:
        lines += [f"> Missing: {_md_text(', '.join(t.missing))} — `{_repro_hint(t.missing)}` fills it.", ""]
    if t.rows:
        lines.append("| " + " | ".join(_md_escape(c) for c in t.columns) + " |")
        lines.append("| " + " | ".join("---" for _ in t.columns) + " |")
        for r in t.rows:
            lines.append("| " + " | ".join(_md_cell(c) for c in r) + " |")
        lines.append("")
    lines += [f"_{_md_text(n)}_" if i == 0 else _md_text(n) for i, n in enumerate(t.notes)]
    return "\n".join(lines).rstrip() + "\n"


def plot_markdown(p: Plot, rel_dir: str = "plots") -> str:
    title = _md_text(p.title)
    if p.png is None:
        return f"**{title}**: not drawn — missing {_md_text(', '.join(p.missing) or 'data')}.\n"
    extra = f" (partial: missing {', '.join(p.missing)})" if p.missing else ""
    alt = title.replace("[", "(").replace("]", ")")
    return f"![{alt}]({rel_dir}/{p.key}.png)\n\n_{_md_text(p.caption + extra)}_\n"


def to_markdown(report: Report) -> str:
    out = [f"# {_md_text(report.title)}", ""]
    for kind, text in report.banners:
        out += [f"> **{'ALARM' if kind == 'alarm' else 'Note'}:** {_md_text(text)}", ""]
    out += [*map(_md_text, report.context), ""]
    for s in report.sections:
        out += [f"## {_md_text(s.title)}", ""]
        if s.intro:
            out += [f"**{_md_text(s.intro)}**", ""]
        for t in s.tables:
            out += [table_markdown(t, heading=t.title != s.title), ""]
        for p in s.plots:
            out += [plot_markdown(p), ""]
        out += [_md_text(x) for x in s.paragraphs]
    return "\n".join(out).rstrip() + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1150px;margin:24px auto;padding:0 16px;
color:#222;line-height:1.4}
h1{border-bottom:2px solid #444}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#f0f0f0}tr:nth-child(even) td{background:#fafafa}
td a{color:#0645ad;text-decoration:none;border-bottom:1px dotted #0645ad}
.missing{background:#fff4e5;border-left:4px solid #f0a020;padding:4px 10px;margin:.5em 0;font-size:13px}
.note{font-size:12px;color:#555;margin:.2em 0}.caption{font-size:12px;color:#555}
.context{font-size:13px;color:#444}img{max-width:100%;border:1px solid #eee}
nav a{margin-right:12px;font-size:13px}
.banner-alarm{background:#fde8e8;border:2px solid #c0262d;color:#8a1016;padding:8px 12px;margin:.6em 0;font-weight:600}
.banner-info{background:#eef4fb;border-left:4px solid #2f6fb3;padding:6px 12px;margin:.6em 0}
"""


def _html_cell(c: Cell) -> str:
    t = html.escape(c.text)
    if c.url and c.text != EMPTY:
        title = html.escape(f"MLflow run of {c.source}" if c.source else "MLflow run")
        return f'<td><a href="{html.escape(c.url)}" title="{title}">{t}</a></td>'
    return f"<td>{t}</td>"


def table_html(t: Table, heading: bool = True) -> str:
    parts = [f'<h3 id="{t.key}">{html.escape(t.title)}</h3>' if heading else f'<a id="{t.key}"></a>']
    if t.missing:
        parts.append(
            f'<div class="missing">Missing: {html.escape(", ".join(t.missing))} — '
            f"<code>{html.escape(_repro_hint(t.missing))}</code> fills it.</div>"
        )
    if t.rows:
        parts.append(
            "<table><thead><tr>"
            + "".join(f"<th>{html.escape(c)}</th>" for c in t.columns)
            + "</tr></thead><tbody>"
        )
        for r in t.rows:
            parts.append("<tr>" + "".join(_html_cell(c) for c in r) + "</tr>")
        parts.append("</tbody></table>")
    parts += [f'<p class="note">{html.escape(n)}</p>' for n in t.notes]
    return "\n".join(parts)


def plot_html(p: Plot) -> str:
    if p.png is None:
        return (
            f'<h3 id="plot-{p.key}">{html.escape(p.title)}</h3><div class="missing">Not drawn — missing '
            f"{html.escape(', '.join(p.missing) or 'data')}.</div>"
        )
    b64 = base64.b64encode(p.png).decode("ascii")
    extra = f" (partial: missing {', '.join(p.missing)})" if p.missing else ""
    return (
        f'<h3 id="plot-{p.key}">{html.escape(p.title)}</h3>'
        f'<img alt="{html.escape(p.title)}" src="data:image/png;base64,{b64}">'
        f'<p class="caption">{html.escape(p.caption + extra)}</p>'
    )


def _linked(text: str) -> str:
    """Escaped text whose Markdown links ``[label](href)`` become HTML links."""
    out, pos = [], 0
    for m in re.finditer(r"\[([^\]]+)\]\(([^)\s]+)\)", text):
        out.append(html.escape(text[pos : m.start()]))
        href = m.group(2)
        if href.endswith("report/report.md"):  # the HTML report links the other HTML report
            href = href.removesuffix(".md") + ".html"
        out.append(f'<a href="{html.escape(href)}">{html.escape(m.group(1))}</a>')
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def to_html(report: Report) -> str:
    nav = " ".join(f'<a href="#{s.key}">{html.escape(s.title)}</a>' for s in report.sections)
    body = [
        f"<h1>{html.escape(report.title)}</h1>",
        *[f'<div class="banner-{kind}">{_linked(text)}</div>' for kind, text in report.banners],
        *[f'<p class="context">{html.escape(c)}</p>' for c in report.context],
        f"<nav>{nav}</nav>",
    ]
    for s in report.sections:
        body.append(f'<h2 id="{s.key}">{html.escape(s.title)}</h2>')
        if s.intro:
            body.append(f"<p><strong>{html.escape(s.intro)}</strong></p>")
        body += [table_html(t, heading=t.title != s.title) for t in s.tables]
        body += [plot_html(p) for p in s.plots]
        body += [f"<p>{html.escape(x)}</p>" for x in s.paragraphs]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(report.title)}</title><style>{_CSS}</style></head>\n<body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )
