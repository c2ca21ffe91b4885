"""Links and user text in the pages and Markdown we write, as a stranger's input would reach them.

A run, sweep or rater name comes from whoever wrote the sweep file or typed into the rating page;
written into HTML or Markdown unchanged, ``[click](javascript:...)`` becomes a script link and
``<img src=x onerror=...>`` a script in any renderer that allows HTML. Three helpers:

- :func:`safe_href`: a link target a browser follows only to a page (relative, ``#fragment``,
  ``http(s)``), read the way a browser reads it; ``None`` for anything else;
- :func:`html_link`: ``<a href>`` for a safe target, the bare text otherwise (``sgm.eval.html``);
- :func:`md_text` escapes a user string for Markdown and HTML; :func:`defuse_links` turns every
  Markdown link, image, autolink and raw HTML ``href``/``src`` with an unsafe target into text.
"""

from __future__ import annotations

import html
import re

#: The only schemes a generated link may name.
SCHEMES = frozenset({"http", "https"})
_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*):")
_STRIPPED = re.compile(r"[\t\n\r]")  # browsers drop these anywhere in a URL ...
_ENDS = "".join(chr(c) for c in range(0x21))  # ... and C0 controls and spaces at its ends
_MD_SPECIAL = re.compile(r"([\\`*_\[\]|~!#])")


def safe_href(url: object) -> str | None:
    """``url`` as a browser would follow it, when that is relative, ``#...`` or ``http(s):``.

    Browsers remove tab, CR and LF anywhere and C0 controls at the ends before they read the
    scheme (``java\\tscript:`` runs a script), and treat ``\\`` like ``/`` (``/\\host`` is another
    host): the check reads the URL the same way, and answers with the URL it read.
    """
    if not isinstance(url, str):
        return None
    seen = _STRIPPED.sub("", url).strip(_ENDS)
    if not seen or any(ord(c) < 0x20 or ord(c) == 0x7F for c in seen):
        return None
    if seen[:2].replace("\\", "/") == "//":  # a network-path reference: another host, any scheme
        return None
    m = _SCHEME.match(seen)
    if m:
        return seen if m.group(1).lower() in SCHEMES else None
    head = re.split(r"[/?#\\]", seen, maxsplit=1)[0]
    return None if ":" in head else seen  # a colon before the path could read as a scheme


def html_link(label_html: str, target_html: str) -> str:
    """``<a href>`` around ``label_html`` (already escaped) for a safe target, else the label alone.

    ``target_html`` is Markdown text already HTML-escaped; it is unescaped first so that
    ``&#106;avascript:`` is judged as the ``javascript:`` a browser would decode it to.
    """
    href = safe_href(html.unescape(target_html))
    return f'<a href="{html.escape(href, quote=True)}">{label_html}</a>' if href else label_html


def md_text(value: object) -> str:
    """A user string as literal text in Markdown (no link, emphasis, table cell break or HTML).

    ``& < >`` become entities (safe in renderers with or without HTML); Markdown punctuation is
    backslash-escaped; control characters (a line break would end a table row) become spaces.
    """
    text = re.sub(r"[\x00-\x1f\x7f]", " ", str(value))
    return _MD_SPECIAL.sub(r"\\\1", html.escape(text, quote=False))


_INLINE = re.compile(r"(!?)\[((?:\\.|[^\]\\])*)\]\(\s*(<[^>]*>|[^()\s]*(?:\([^()\s]*\)[^()\s]*)*)(\s+\"[^\"]*\")?\s*\)")
_AUTOLINK = re.compile(r"<([A-Za-z][A-Za-z0-9+.\-]{1,31}:[^<>\s]*)>")
_REFDEF = re.compile(r"^( {0,3})\[([^\]]+)\]:[ \t]*(<[^>]*>|\S+)", re.M)
_ATTR = re.compile(r"""(?i)\b(href|src|action|formaction|xlink:href)\s*=\s*("[^"]*"|'[^']*'|[^\s>]+)""")


def _unsafe(target: str) -> bool:
    target = target[1:-1] if target.startswith("<") and target.endswith(">") else target
    return safe_href(html.unescape(target)) is None


def defuse_links(md: str) -> str:
    """``md`` with every link whose target is not relative, ``#`` or ``http(s)`` made plain text.

    Covers inline links and images ``[t](u)``, autolinks ``<u>``, reference definitions
    ``[t]: u`` and raw HTML attributes ``href=`` / ``src=`` (the tag's ``<`` is escaped).
    """
    md = _INLINE.sub(lambda m: (f"{m.group(1)}\\[{m.group(2)}\\]({m.group(3)})" if _unsafe(m.group(3))
                                else m.group(0)), md)
    md = _AUTOLINK.sub(lambda m: f"&lt;{m.group(1)}&gt;" if _unsafe(m.group(1)) else m.group(0), md)
    md = _REFDEF.sub(lambda m: f"{m.group(1)}\\[{m.group(2)}\\]: {m.group(3)}" if _unsafe(m.group(3))
                     else m.group(0), md)
    return re.sub(r"<([A-Za-z][^<>]*)>", _defuse_tag, md)


def _defuse_tag(m: re.Match) -> str:
    """A raw HTML tag with an unsafe URL attribute or an ``on...=`` handler, as text."""
    tag = m.group(1)
    bad = re.search(r"(?i)(^|\s)on[a-z]+\s*=", tag) or any(
        _unsafe(v.group(2).strip("\"'")) for v in _ATTR.finditer(tag))
    return f"&lt;{tag}&gt;" if bad else m.group(0)
