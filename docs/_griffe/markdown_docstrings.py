"""A griffe extension for the API pages: slidejax's docstrings are Markdown, with two habits
that plain Python-Markdown reads differently from a person.

- A list follows its heading line directly (`**Arguments:**` then `- ...`). Python-Markdown
  starts a list only after a blank line, so one is inserted before a list and after it.
- Examples are doctest lines (`>>> ...`). They become a fenced `pycon` block, which would
  otherwise be read as nested block quotes.

The docstrings themselves are left as they are; this runs only when the site is built.
"""

from __future__ import annotations

import re

import griffe

_ITEM = re.compile(r"^(?:[-*+]|\d+\.) ")


def markdown_lists_and_doctests(text: str) -> str:
    out: list[str] = []
    in_list = False
    in_doctest = False
    in_fence = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
            out.append(line)
            continue
        if in_fence:
            out.append(line)
            continue
        if line.startswith((">>>", "...")) and (in_doctest or line.startswith(">>>")):
            if not in_doctest:
                if out and out[-1].strip():
                    out.append("")
                out.append("```pycon")
                in_doctest = True
            out.append(line)
            continue
        if in_doctest:
            out.append("```")
            in_doctest = False
            if line.strip():
                out.append("")
        blank = not line.strip()
        if _ITEM.match(line):
            if not in_list and out and out[-1].strip():
                out.append("")
            in_list = True
        elif in_list and not blank and not line.startswith(" "):
            # a paragraph right after a list: end the list rather than continue its last item
            out.append("")
            in_list = False
        elif blank:
            in_list = False
        out.append(line)
    if in_doctest:
        out.append("```")
    return "\n".join(out)


class MarkdownDocstrings(griffe.Extension):
    """Rewrite each docstring as above, as griffe loads it."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_lists_and_doctests(obj.docstring.value)
