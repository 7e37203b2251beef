"""numba's on-disk cache, kept in step with the package's sources.

The kernels are compiled with ``cache=True``: numba writes each one's machine code next to its
module (``__pycache__/*.nbi``, ``*.nbc``) and reuses it while *that module's* file keeps its
modification time and size. It does not look at the modules a kernel calls into or reads
constants from: a kernel of ``fused.py`` inlines ``obstacle_bounds``'s functions and freezes its
table indices (``OI_*``) into its code. When ``obstacle_bounds.py`` changes and ``fused.py``
does not (an edited checkout, a reused environment, an upgrade that keeps a file's time), the
cached ``fused_step`` reads the old indices: wrong addresses, then a segmentation fault (seen
in CI on a reused virtual environment).

:func:`clear_stale` fixes that at import: a digest of the source files the kernels can read
(``KERNEL_PARTS``) is kept beside the cache; when it differs, every cached kernel of the package
is deleted before any is loaded, and numba compiles them afresh (about 85 s of CPU, once).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

STAMP = "mgddf-jit-sources.sha256"  # in the package's top __pycache__
# what the kernels can read: they live in maths/ and step/, which import only the layers below
# them (tests/test_layers.py): an edit of io/, loops/ or commands/ keeps the cache
KERNEL_PARTS = ("exceptions.py", "checks", "maths", "model", "step")


def _sources(package: Path, parts: tuple[str, ...] | None) -> list[Path]:
    """The package's Python files, or those of its top-level ``parts`` (files or folders)."""
    if parts is None:
        return sorted(package.rglob("*.py"))
    out = []
    for part in parts:
        path = package / part
        out += [path] if path.is_file() else sorted(path.rglob("*.py"))
    return sorted(out)


def sources_digest(package: Path, parts: tuple[str, ...] | None = None) -> str:
    """The SHA-256 of the package's Python sources (of its ``parts`` only, when given): each
    file's path (relative, POSIX) and bytes, in sorted order."""
    h = hashlib.sha256()
    for path in _sources(package, parts):
        h.update(path.relative_to(package).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _numba_roots() -> list[Path]:
    """The directories numba caches into when a module's ``__pycache__`` is not used:
    ``NUMBA_CACHE_DIR`` when set, and numba's user-wide cache directory."""
    roots = []
    if os.environ.get("NUMBA_CACHE_DIR"):
        roots.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    try:
        from numba.misc.appdirs import AppDirs

        roots.append(Path(AppDirs(appname="numba", appauthor=False).user_cache_dir))
    except Exception:  # pragma: no cover - a numba without its appdirs
        pass
    return roots


def _cache_dirs(package: Path) -> list[Path]:
    """Where numba may keep the package's kernels: each ``__pycache__`` of the package, and
    each source directory's mirror under ``_numba_roots`` (numba's
    ``get_suitable_cache_subpath``: the directory's name, ``_``, the SHA-1 of its absolute
    path)."""
    dirs = [package, *(d for d in package.rglob("*") if d.is_dir() and d.name != "__pycache__")]
    out = [d / "__pycache__" for d in dirs]
    for root in _numba_roots():
        for d in dirs:
            path = os.path.abspath(d)
            out.append(root / f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}")
    return [d for d in out if d.is_dir()]


def _stamps(package: Path) -> Iterator[Path]:
    """Where the digest may be kept: the package's top ``__pycache__`` first (yielded before
    numba is imported), then (a read-only install) numba's own cache directories."""
    yield package / "__pycache__" / STAMP
    key = hashlib.sha1(os.path.abspath(package).encode()).hexdigest()
    for root in _numba_roots():
        yield root / f"{STAMP}-{key}"


def clear_stale(package: Path, parts: tuple[str, ...] | None = None) -> int:
    """Delete the package's cached kernels when its sources changed since they were written
    (no stamp of ``_stamps`` holds the sources' digest), then record the digest where it
    can be written. ``parts``: the sources the kernels can read (:func:`sources_digest`; None:
    all). Returns the files deleted. Never raises: on a read-only install it deletes and
    records what it can. The usual case -- the package's own stamp holds the digest -- reads
    one file and does not import numba (~0.5 s: the commands that refuse their input do so
    before numba is loaded)."""
    digest = sources_digest(package, parts)
    for stamp in _stamps(package):
        try:
            if stamp.read_text() == digest:
                return 0
        except OSError:
            pass
    deleted = 0
    for d in _cache_dirs(package):
        for f in [*d.glob("*.nbi"), *d.glob("*.nbc")]:
            try:
                f.unlink()
                deleted += 1
            except OSError:
                pass
    for stamp in _stamps(package):
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
            tmp.write_text(digest)
            os.replace(tmp, stamp)
            break
        except OSError:
            continue
    return deleted
