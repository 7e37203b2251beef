"""A Sphinx directive that prints a command's ``--help`` from its own parser.

``.. cli-help:: run`` (MyST: a ``{cli-help}`` fence) renders ``mgddf run --help`` as a literal
block, made by ``mgddf_pin``'s parser at build time, so a renamed or new flag is in the docs
the moment it is in the code.
"""

from __future__ import annotations

import contextlib
import io

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


class CliHelp(SphinxDirective):
    required_arguments = 1  # the sub-command, e.g. "run"

    def run(self) -> list[nodes.Node]:
        from mgddf_pin.commands.cli import build_parser

        parser = build_parser()
        sub = parser._subparsers._group_actions[0].choices[self.arguments[0]]  # noqa: SLF001
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            sub.print_help()
        return [nodes.literal_block(buf.getvalue(), buf.getvalue())]


def setup(app):
    app.add_directive("cli-help", CliHelp)
    return {"parallel_read_safe": True}
