"""Writing command outputs safely: never over an input, never over an existing file unasked, and never
a half-written file under the final name.

A command writes to a temporary name beside the output and renames it into place only when it
finished: an interrupted or failed run leaves the previous file (or nothing) there, not a truncated
bag. `process copy.mcap -o copy.mcap` used to truncate its input and exit 0.
"""
from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path

from .errors import InputError


class OutputError(InputError):
    """An output the command refuses to write (it is an input, or exists without --overwrite)."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(out, inputs=(), overwrite: bool = False) -> Path:
    """The output path, refused (OutputError naming it) when it is, or holds, one of the inputs, or
    exists and `overwrite` is off."""
    out = Path(out)
    for i in inputs:
        i = Path(i)
        if _same(out, i) or (out.is_dir() and i.resolve().is_relative_to(out.resolve())):
            raise OutputError(f"{out}: is the input {i} (or holds it); choose another output")
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: exists (choose another name or give --overwrite)")
    return out


def prepare_folder(out, ours, inputs=(), overwrite: bool = False) -> Path:
    """The output folder `out`, created empty, for a command that writes the files matching the glob
    patterns `ours`. One that holds anything is refused without `overwrite`; with it, the files matching
    `ours` are deleted, and a folder holding anything else is refused (not ours to delete)."""
    out = check_output(out, inputs, overwrite=True)  # the inputs only: an existing folder is decided here
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, the output a folder")
    held = sorted(out.iterdir()) if out.is_dir() else []
    if held and not overwrite:
        raise OutputError(f"{out}: not empty ({_names(held)}); choose another folder or give --overwrite "
                          f"to replace an earlier run's results")
    others = [p for p in held if not (p.is_file() and any(p.match(g) for g in ours))]
    if others:
        raise OutputError(f"{out}: holds {_names(others)}, not written by this command; --overwrite replaces "
                          f"only {', '.join(ours)}: move them or choose another folder")
    for p in held:
        p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def _names(paths) -> str:
    """'a.npz' or 'a.npz and 3 more', for messages."""
    return paths[0].name + (f" and {len(paths) - 1} more" if len(paths) > 1 else "")


@contextmanager
def output_path(out, inputs=(), overwrite: bool = False):
    """Yield a temporary path beside `out` (a file or a folder); on success it replaces `out`, on any
    error it is removed and `out` is left as it was."""
    out = check_output(out, inputs, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    _remove(tmp)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if out.is_dir() and not tmp.is_dir():
        raise OutputError(f"{out}: is a folder, the output a file")
    if out.is_dir():
        shutil.rmtree(out)  # --overwrite of a folder output (bag-to-capture)
    os.replace(tmp, out)


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists():
        p.unlink()
