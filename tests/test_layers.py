"""The package's layers import one way (ARCHITECTURE.md): commands -> loops -> io -> step ->
model -> maths -> checks -> exceptions. A module may import its own layer and the ones below,
never one above -- at the top of the file or inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mgddf_pin"
LAYERS = ["exceptions", "checks", "maths", "model", "step", "io", "loops", "commands"]


def _layer(dotted: str) -> int | None:
    """The rank of module ``mgddf_pin.<dotted>``; None for the package root (the public API,
    which imports from every layer)."""
    head = dotted.split(".")[0] if dotted else ""
    return LAYERS.index(head) if head in LAYERS else None


def _imports(path: Path) -> list[tuple[int, str]]:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = list(rel.parts)
    package = parts[:-1]  # the package a relative import starts from (a module's, or its own)
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                target = [*base, *(node.module.split(".") if node.module else [])]
            elif node.module and node.module.startswith("mgddf_pin"):
                target = node.module.split(".")[1:]
            else:
                continue
            for a in node.names:  # `from .. import io` names the layer in the imported name
                found.append((node.lineno, ".".join(target or [a.name])))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("mgddf_pin."):
                    found.append((node.lineno, a.name.split(".", 1)[1]))
    return found


def test_every_layer_is_a_folder_and_nothing_else_sits_at_the_top():
    top = sorted(p.stem for p in PACKAGE.iterdir()
                 if (p.suffix == ".py" or (p.is_dir() and (p / "__init__.py").exists())))
    assert top == sorted(["__init__", *LAYERS])


def test_imports_run_downwards_only():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        own = _layer(".".join(path.relative_to(PACKAGE).with_suffix("").parts))
        if own is None:
            continue
        for line, target in _imports(path):
            rank = _layer(target)
            if rank is not None and rank > own:
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {target} "
                             f"({LAYERS[own]} -> {LAYERS[rank]})")
    assert not wrong, "\n".join(wrong)
