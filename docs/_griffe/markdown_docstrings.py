"""A griffe extension for the API pages; it runs only when the site is built, and changes
nothing in the package.

Docstrings. slidejax's docstrings are Markdown with two habits that Python-Markdown reads
differently from a person:

- A list follows its heading line directly (`**Arguments:**` then `- ...`). Python-Markdown
  starts a list only after a blank line, so one is inserted before a list and after it.
- Examples are doctest lines (`>>> ...`). They become a fenced `pycon` block; otherwise
  they would be read as nested block quotes.

Signatures. Bodies, strategies, settings and results are `equinox.Module`s: dataclasses
whose `__init__` is made at run time, so static analysis finds none and the page would show
no signature. For such a class without an `__init__` of its own, one is made from its
annotated fields (parents first, as dataclasses order them), with their defaults
(`eqx.field(default=...)` included, `init=False` fields left out), as griffe's own
dataclasses extension does for `@dataclass`.
"""

from __future__ import annotations

import re

import griffe

_ITEM = re.compile(r"^(?:[-*+]|\d+\.) ")
_MODULE_LIBRARIES = ("equinox", "optimistix", "diffrax", "lineax")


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


def _path(expr) -> str:
    return expr if isinstance(expr, str) else expr.canonical_path


def _is_module_class(cls: griffe.Class) -> bool:
    """Whether `cls` derives from an equinox Module (directly or through a loaded parent)."""
    return any(_path(base).split(".")[0] in _MODULE_LIBRARIES for c in [cls, *cls.mro()] for base in c.bases)


def _field_call(value):
    """The `eqx.field(...)` call of a field's value, or None."""
    if isinstance(value, griffe.ExprCall) and _path(value.function).split(".")[-1] == "field":
        return {a.name: a.value for a in value.arguments if isinstance(a, griffe.ExprKeyword)}
    return None


def _fields(cls: griffe.Class) -> list[griffe.Parameter]:
    parameters: dict[str, griffe.Parameter] = {}
    for c in reversed([cls, *cls.mro()]):  # griffe's `mro()` leaves the class itself out
        for member in c.members.values():
            if member.is_alias or not member.is_attribute or member.annotation is None:
                continue
            labels = member.labels
            if "property" in labels or ("class-attribute" in labels and "instance-attribute" not in labels):
                continue  # properties and ClassVars are not fields
            default = member.value
            field = _field_call(default)
            if field is not None:
                if str(field.get("init", "True")) == "False":
                    continue
                default = field.get("default")
            parameters[member.name] = griffe.Parameter(
                member.name,
                annotation=member.annotation,
                kind=griffe.ParameterKind.positional_or_keyword,
                default=default,
            )
    return list(parameters.values())


def _add_module_inits(obj: griffe.Object) -> None:
    for member in list(obj.members.values()):
        if member.is_alias:
            continue
        if member.is_class:
            if "__init__" not in member.members and _is_module_class(member):
                init = griffe.Function(
                    "__init__",
                    lineno=0,
                    endlineno=0,
                    parent=member,
                    parameters=griffe.Parameters(
                        griffe.Parameter("self", kind=griffe.ParameterKind.positional_or_keyword),
                        *_fields(member),
                    ),
                    returns="None",
                )
                member.set_member("__init__", init)
            _add_module_inits(member)
        elif member.is_module:
            _add_module_inits(member)


class MarkdownDocstrings(griffe.Extension):
    """Rewrite each docstring as above, as griffe loads it, and give Modules a signature."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_lists_and_doctests(obj.docstring.value)

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        _add_module_inits(pkg)
