"""Output paths: every file or folder a command writes is checked here, before the work starts.

One rule for every command (``run --out/--html/--export``, ``sim --out``, ``replay --html``,
``export --out``, ``sweep --out``, ``compare --out``):

* the path is not empty and not on a pseudo file system (``/proc``, ``/sys``, ``/dev``);
* its folder (the parent) exists and is a folder; no folder is created but the output folder
  itself (``sweep --out DIR``), and never its parents;
* a **file** output is not an existing folder, nor a device, pipe or socket (an existing
  regular file is replaced, as before); its name fits the file system (``NAME_MAX``);
* a **folder** output is a folder when it exists (not the file system's root ``/``), else
  its parent is writable;
* a probe file is created and removed in the folder that will receive the output, so a
  read-only, full-permission-less or otherwise unwritable place fails now, in one line, not
  after the run.

A failure is an :class:`~mgddf_pin.exceptions.OutputError` naming the flag, the path, why, and
the fix. :func:`writing` turns an ``OSError`` of the write itself (a disk filling up during the
run) into the same error.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..exceptions import OutputError

__all__ = ["check_npz_output", "check_output", "npz_path", "writing"]

PSEUDO_ROOTS = ("/proc", "/sys", "/dev")


def npz_path(path: str | Path) -> Path:
    """The file ``numpy.savez`` writes for ``path``: ``.npz`` appended when it lacks it."""
    p = Path(path)
    return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")


def check_npz_output(path: str | Path, flag: str) -> Path:
    """:func:`check_output` of a record file: ``path`` itself must not be a folder (``--out
    DIR`` is refused, not written as ``DIR.npz`` beside it), and the ``.npz`` file written
    (:func:`npz_path`) must be writable. Returns the path that will be written."""
    text = os.fspath(path)
    if not text.strip():
        raise OutputError(f"{flag} is empty; give a file path such as run.npz")
    try:
        is_dir = Path(text).is_dir() or Path(text).name in ("", ".", "..")
    except OSError:  # a name too long, ...: check_output says why
        is_dir = False
    if is_dir:
        raise OutputError(f"{flag} {text!r} is a folder; give a file path inside it "
                          f"(e.g. {str(Path(text) / 'run.npz')!r})")
    return check_output(npz_path(text), flag)


def _why(exc: OSError) -> str:
    return os.strerror(exc.errno) if exc.errno else str(exc)


def check_output(path: str | Path, flag: str, folder: bool = False) -> Path:
    """Check that ``path`` can be written (see the module doc) and return it as a ``Path``.

    flag: the option that named it (``--out``), for the message.
    folder: the output is a folder (created by the caller if missing), not a file.
    Raises :class:`.OutputError`.
    """
    text = os.fspath(path)
    if not str(text).strip():
        raise OutputError(f"{flag} is empty; give a {'folder' if folder else 'file'} path")
    p = Path(text)
    what = "folder" if folder else "file"
    absolute = Path(os.path.abspath(p))
    real = Path(os.path.realpath(p))
    for root in PSEUDO_ROOTS:
        for q in (absolute, real):
            if q == Path(root) or Path(root) in q.parents:
                raise OutputError(f"{flag} {text!r} is on the pseudo file system {root}, where "
                                  f"no {what} can be written; choose a path on a disk")
    if folder and absolute == Path(absolute.anchor):
        raise OutputError(f"{flag} {text!r} is the root of the file system; give a folder of "
                          f"the output's own")
    parent = absolute.parent
    if not parent.exists():
        raise OutputError(f"{flag} {text!r}: folder {str(parent)!r} does not exist; create it "
                          f"first or choose another path")
    if not parent.is_dir():
        raise OutputError(f"{flag} {text!r}: {str(parent)!r} is not a folder; choose another "
                          f"path")
    try:
        st = os.stat(absolute)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{flag} {text!r} cannot be used ({_why(exc)}); choose another "
                          f"path") from exc
    target = parent
    if st is not None:
        is_dir = stat.S_ISDIR(st.st_mode)
        if folder and not is_dir:
            raise OutputError(f"{flag} {text!r} exists and is not a folder; remove it or "
                              f"choose another folder")
        if not folder and is_dir:
            raise OutputError(f"{flag} {text!r} is a folder; give a file path inside it "
                              f"(e.g. {str(p / ('out' + (p.suffix or '')))!r})")
        if not folder and not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{flag} {text!r} is not a regular file (a device, pipe or "
                              f"socket); choose a file path")
        if folder:
            target = absolute
    try:
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(absolute.name.encode(errors="surrogateescape")) > name_max:
        raise OutputError(f"{flag}: the name {absolute.name[:40]!r}... is longer than the "
                          f"{name_max} bytes a file name can have here; choose a shorter name")
    try:
        fd, probe = tempfile.mkstemp(prefix=".mgddf-probe-", dir=target)
    except OSError as exc:
        raise OutputError(f"{flag} {text!r}: cannot write in {str(target)!r} ({_why(exc)}); "
                          f"choose a writable place") from exc
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return p


@contextlib.contextmanager
def writing(path: str | Path, flag: str) -> Iterator[None]:
    """Turn an ``OSError`` raised while writing ``path`` into :class:`.OutputError`."""
    try:
        yield
    except OSError as exc:
        full = " (the disk is full)" if exc.errno == errno.ENOSPC else ""
        raise OutputError(f"{flag} {os.fspath(path)!r}: writing failed ({_why(exc)}){full}; "
                          f"check the free space and permissions, or choose another path"
                          ) from exc
