"""One self-contained HTML page: escaped text, tables, PNGs embedded as data URIs, no script,
no external resource, so a report opens anywhere (a mail attachment, an offline machine)."""
import base64
import html
import re
from pathlib import Path

STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 70em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th { background: #eee; } td.t, th.t { text-align: left; }
img { max-width: 100%; display: block; margin: 0.6em 0; }
.warn { color: #a40; font-weight: bold; } .ok { color: #080; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def esc(value):
    return html.escape(str(value), quote=True)


def png_tag(png, alt):
    """An <img> holding the PNG bytes themselves (base64 data URI)."""
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{esc(alt)}" src="data:image/png;base64,{data}">'


def table(header, rows, text_columns=1):
    """An HTML table; the first `text_columns` columns are left-aligned text, the rest
    (numbers, already formatted) right-aligned. Cells are escaped."""
    def cell(tag, k, v):
        cls = ' class="t"' if k < text_columns else ""
        return f"<{tag}{cls}>{esc(v)}</{tag}>"
    out = ["<table>", "<tr>" + "".join(cell("th", k, h) for k, h in enumerate(header)) + "</tr>"]
    out += ["<tr>" + "".join(cell("td", k, v) for k, v in enumerate(r)) + "</tr>" for r in rows]
    return "\n".join(out + ["</table>"])


def paragraph(text, cls=None):
    return f'<p class="{cls}">{esc(text)}</p>' if cls else f"<p>{esc(text)}</p>"


def page(title, body_parts):
    """The whole document: UTF-8, the style inline, the parts in order."""
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{esc(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
            f"<h1>{esc(title)}</h1>\n" + "\n".join(body_parts) + "\n</body>\n</html>\n")


# ------------------------------------------------------------ the study's report.md as HTML
_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")
_CODE = re.compile(r"`([^`]+)`")


def _inline(text, base_dir):
    """Escape a line, then turn `code` and ![alt](file.png) (read from base_dir and
    embedded) into HTML; an image file that is missing stays as its alt text."""
    parts, last = [], 0
    for m in _IMAGE.finditer(text):
        parts.append(_CODE.sub(r"<code>\1</code>", esc(text[last:m.start()])))
        path = Path(base_dir) / m.group(2)
        parts.append(png_tag(path.read_bytes(), m.group(1)) if path.is_file()
                     else esc(f"[{m.group(1)}: {m.group(2)} missing]"))
        last = m.end()
    parts.append(_CODE.sub(r"<code>\1</code>", esc(text[last:])))
    return "".join(parts)


def markdown_page(text, base_dir, title):
    """The subset of Markdown the study writes (headings, pipe tables, '- ' lists,
    paragraphs, images, `code`) as one page with its images embedded."""
    out, rows, items = [], [], []

    def flush():
        if rows:
            head, body = rows[0], [r for r in rows[1:] if not set("".join(r)) <= set("-: ")]
            out.append("<table>\n<tr>" + "".join(f"<th>{_inline(h, base_dir)}</th>"
                                                 for h in head) + "</tr>")
            out.extend("<tr>" + "".join(f"<td>{_inline(c, base_dir)}</td>" for c in r)
                       + "</tr>" for r in body)
            out.append("</table>")
            rows.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>")
            items.clear()

    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|"):
            rows.append([c.strip() for c in s.strip("|").split("|")])
            continue
        if s.startswith("- "):
            items.append(_inline(s[2:], base_dir))
            continue
        flush()
        level = len(s) - len(s.lstrip("#"))
        if 1 <= level <= 6 and s[level:level + 1] == " ":
            n = min(level + 1, 6)                    # page() gives the one <h1>
            out.append(f"<h{n}>{_inline(s[level + 1:], base_dir)}</h{n}>")
        elif s:
            out.append(f"<p>{_inline(s, base_dir)}</p>")
    flush()
    return page(title, out)
