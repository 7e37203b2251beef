"""Sphinx configuration of mgddf_pin's documentation (``docs/``).

Build: ``pip install '.[docs]' && sphinx-build -W --keep-going -n -b html docs docs/_build/html``
(``-W``: warnings are errors, ``-n``: every cross-reference must resolve), as ``.ci/run`` does.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "mgddf_pin"
author = "the mgddf_pin developers"
copyright = "2026, the mgddf_pin developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_parser",
    "cli_help",  # docs/_ext/cli_help.py: a command's --help, from its parser
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
exclude_patterns = ["_build"]
html_theme = "furo"
html_title = "mgddf_pin"
html_static_path: list[str] = []

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "ignore-module-all": True}
napoleon_numpy_docstring = True
napoleon_google_docstring = False

# every cross-reference must resolve (-n); the third-party types we cannot link without the
# network (intersphinx downloads its inventories) are listed here, nothing of ours
nitpicky = True
nitpick_ignore_regex = [
    ("py:.*", r"(numpy|np|pinocchio|pin|proxsuite|numba|mujoco|dask|distributed|pyarrow|"
              r"rosbags|meshcat|cyclonedds|argparse|collections|typing|pathlib|ctypes|decimal|"
              r"concurrent|threading|fractions|dataclasses|enum|io|os|subprocess)\..*"),
    ("py:class", r"(Path|Decimal|Any|Callable|Iterable|Iterator|Mapping|Sequence|NDArray|"
                 r"ndarray|array_like|optional|callable|sequence|mapping|str|int|float|bool|"
                 r"'?(float64|int64|int32|uint32|uint8|bool_|byte)'?)"),
    ("py:class", r".*\._[A-Za-z].*"),  # a private class in a signature (not documented)
    ("py:class", r"(Play|Target|string)"),  # type aliases in signatures (Callable[...])
]


# Our docstrings list fields as ``name: text`` lines, a longer text continuing on indented
# lines (readable in the source and in ``help()``). reStructuredText reads such a continuation
# as a block quote, so at build time each ``name: text`` line of a list becomes a bullet.
_FIELD = __import__("re").compile(r"^(\s*)([a-z_][a-z_0-9]*(?:, [a-z_][a-z_0-9]*)*): (\S.*)$")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _fields_as_bullets(app, what, name, obj, options, lines: list[str]) -> None:
    out: list[str] = []
    base = None  # the indent of the list being converted
    for i, line in enumerate(lines):
        m = _FIELD.match(line)
        nxt = next((ln for ln in lines[i + 1:] if ln.strip()), "")
        prev = lines[i - 1] if i else ""
        listed = m and (
            (nxt and _indent(nxt) > len(m.group(1)))  # an indented continuation follows
            or _FIELD.match(nxt) or (base is not None and _indent(line) == base)
            or _FIELD.match(prev))
        if listed:
            base = len(m.group(1))
            names = ", ".join(f"``{n}``" for n in m.group(2).split(", "))
            if out and out[-1].strip() and not out[-1].lstrip().startswith("* "):
                out.append("")  # a list starts after a blank line
            out.append(f"{m.group(1)}* {names}: {m.group(3)}")
        elif base is not None and line.strip() and _indent(line) > base:
            out.append(" " * (base + 2) + line.lstrip())
        else:
            if base is not None and line.strip():
                out.append("")  # the list ends with a blank line
            base = None if line.strip() else base
            out.append(line)
    lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _fields_as_bullets)
