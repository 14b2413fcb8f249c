"""Writing command outputs safely: never over an input, never over an existing file unasked, and never
a half-written file under the final name.

A command writes to a temporary name beside the output and renames it into place only when it
finished: an interrupted or failed run leaves the previous file (or nothing) there, not a truncated
bag. `process copy.mcap -o copy.mcap` used to truncate its input and exit 0.
"""
from __future__ import annotations

import os
import shutil
import signal
import threading
from contextlib import contextmanager
from fnmatch import fnmatchcase
from pathlib import Path, PurePosixPath

from .errors import InputError


# what synth and bag-to-capture write in a capture folder (an earlier run's files that --overwrite replaces)
CAPTURE_FILES = ("rig.yaml", "images/*/*.png", "masks/*/*.png", "background/*.png", "truth/*.npz")


class OutputError(InputError):
    """An output the command refuses to write (it is an input, or exists without --overwrite)."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _inside(a: Path, b: Path) -> bool:
    """Whether `a` is `b` or lies inside it (symbolic links and '..' resolved)."""
    try:
        return Path(a).resolve().is_relative_to(Path(b).resolve())
    except (OSError, RuntimeError):  # a link loop
        return False


def covered(i) -> Path:
    """What an input covers: itself, or for a file in a rosbag2 folder (metadata.yaml beside it) the
    folder: one more .mcap written there and the folder no longer reads as one bag."""
    i = Path(i)
    if i.is_file() and (i.parent / "metadata.yaml").is_file():
        return i.parent
    return i


def check_output(out, inputs=(), overwrite: bool = False) -> Path:
    """The output path, refused (OutputError naming it) when it is, holds or lies inside one of the
    inputs (a folder input, a capture or a rosbag2 folder, covers everything in it), or exists and
    `overwrite` is off."""
    out = Path(out)
    for i in inputs:
        i = Path(i)
        if _same(out, i) or (out.is_dir() and _inside(i, out)):
            raise OutputError(f"{out}: is the input {i} (or holds it); choose another output")
        area = covered(i)
        if area.is_dir() and _inside(out, area):
            what = "the rosbag2 folder of the input" if area != i else "the input folder"
            raise OutputError(f"{out}: is inside {what} {area}; outputs never go into an input: choose a "
                              f"path outside it")
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: exists (choose another name or give --overwrite)")
    return out


def prepare_folder(out, ours, inputs=(), overwrite: bool = False) -> Path:
    """The output folder `out`, created empty, for a command that writes the files matching the glob
    patterns `ours` (relative to the folder: '*.npz', 'images/*/*.png'). One that holds anything is
    refused without `overwrite`; with it, the files matching `ours` are deleted, and a folder holding
    anything else is refused (not ours to delete)."""
    out = check_output(out, inputs, overwrite=True)  # the inputs only: an existing folder is decided here
    mine = check_folder(out, ours, overwrite)
    for p in mine:
        p.unlink()
    subs = {out.joinpath(*p.relative_to(out).parts[:k]) for p in mine for k in range(1, len(p.relative_to(out).parts))}
    for d in sorted(subs, key=lambda q: -len(q.parts)):  # our sub-folders, deepest first, once emptied
        if not any(d.iterdir()):
            d.rmdir()
    out.mkdir(parents=True, exist_ok=True)
    return out


def check_folder(out, ours, overwrite: bool = False) -> list[Path]:
    """The files of an existing output folder `out` that `overwrite` may replace (those matching the
    patterns `ours`, see prepare_folder); refused (OutputError) when `out` is a file, holds anything
    without `overwrite`, or holds anything else (a file or folder that matches no pattern)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file, the output a folder")
    if not out.is_dir():
        return []
    mine, others = _contents(out, ours)
    if (mine or others) and not overwrite:
        raise OutputError(f"{out}: exists and is not empty ({_names(out, mine + others)}); choose another folder "
                          f"or give --overwrite to replace an earlier run's results")
    if others:
        raise OutputError(f"{out}: holds {_names(out, others)}, not written by this command; --overwrite replaces "
                          f"only {', '.join(ours)}: move them or choose another folder")
    return mine


def _contents(out: Path, ours) -> tuple[list[Path], list[Path]]:
    """(the files under `out` that match a pattern of `ours`, everything else: files that match none,
    and folders on no pattern's way, not looked into). Symbolic links are not followed."""
    patterns = [PurePosixPath(g).parts for g in ours]

    def fits(parts, whole: bool) -> bool:
        return any((len(p) == len(parts) if whole else len(p) > len(parts))
                   and all(fnmatchcase(a, b) for a, b in zip(parts, p)) for p in patterns)

    mine, others = [], []
    todo = [(out, ())]
    while todo:
        folder, rel = todo.pop()
        for e in sorted(folder.iterdir()):
            r = rel + (e.name,)
            if e.is_dir() and not e.is_symlink():
                if fits(r, whole=False):
                    todo.append((e, r))
                else:
                    others.append(e)
            elif fits(r, whole=True):
                mine.append(e)
            else:
                others.append(e)
    return sorted(mine), sorted(others)


def _names(out: Path, paths) -> str:
    """'a.npz' or 'images/cam0/a.npz and 3 more' (relative to `out`), for messages."""
    first = sorted(paths, key=lambda p: (len(p.parts), p))[0]
    return first.relative_to(out).as_posix() + (f" and {len(paths) - 1} more" if len(paths) > 1 else "")


def _is_file(path: Path) -> bool:
    """Something other than a folder is at `path` (False where it cannot be looked at: no permission)."""
    try:
        return path.exists() and not path.is_dir()
    except OSError:
        return False


def make_parent(out, place: Path) -> list[Path]:
    """The folder the output goes in, created where missing (the folders made, outermost first); a path
    through a file, or a folder that cannot be made (read-only, no permission), is refused naming the
    output."""
    # '..' resolved first, for the check and the mkdir alike: 'new/../old' names the folder 'old', which
    # exists, not a 'new/..' and a 'new/../old' to be made (and later removed)
    place = Path(os.path.abspath(place))
    # os.path.exists: False (not an error) for a name the file system refuses, which mkdir then reports
    missing = [a for a in (place.parent, *place.parent.parents) if not os.path.exists(a)][::-1]
    try:
        place.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        remove_folders(missing)  # those made before a deeper one failed
        blocker = next((a for a in (place.parent, *place.parent.parents) if _is_file(a)), None)
        if blocker is not None:
            raise OutputError(f"{out}: cannot be created: {blocker} is a file, not a folder") from None
        raise OutputError(f"{out}: its folder {place.parent} cannot be created ({e.strerror})") from None
    return missing


def remove_folders(made: list[Path]) -> None:
    """Remove the folders make_parent made (outermost first in `made`), innermost first, while empty."""
    for folder in reversed(made):
        try:
            folder.rmdir()
        except OSError:  # not empty (someone else's now), or never made
            if os.path.exists(folder):
                break


# Run before an output replaces its target; one that raises leaves the output as it was. The CLI adds
# one: a SIGTERM whose exception Python swallowed (raised inside a weakref callback or a destructor,
# "Exception ignored in ...") must not end in a complete-looking output and exit 0.
COMMIT_CHECKS: list = []


@contextmanager
def output_path(out, inputs=(), overwrite: bool = False, ours=None):
    """Yield a temporary path beside `out`; on success it replaces `out`, on any error it is removed
    and `out` is left as it was. `out` is a file, or with `ours` (glob patterns, see prepare_folder) a
    folder of such files: an existing folder is replaced only when it holds nothing else, and only with
    `overwrite` unless it is empty. Everything is decided before the caller writes anything."""
    folder = ours is not None
    out = check_output(out, inputs, overwrite or folder)
    place = Path(os.path.abspath(out))  # '.' and 'a/..' name a folder too; links are kept as links
    if folder:
        if place.is_symlink():
            raise OutputError(f"{out}: is a symbolic link; give the folder it points to")
        check_folder(out, ours, overwrite)
        if _inside(Path.cwd(), place):
            raise OutputError(f"{out}: is the working directory (or holds it); choose another folder")
    elif out.is_dir():
        raise OutputError(f"{out}: is a folder, the output a file")
    made = make_parent(out, place)  # removed again (while empty) when nothing is written
    # the output's suffix at the end too: image writers pick the format by it
    tmp = place.with_name(f".{place.name}.partial-{os.getpid()}{place.suffix}")
    _remove(tmp)
    _remove_stale_partials(place)
    try:
        yield tmp
        for check in COMMIT_CHECKS:
            check()
    except OSError as e:  # the temporary beside the output cannot be written: name the output
        _remove(tmp)
        remove_folders(made)
        if e.filename is not None and str(e.filename).startswith(str(tmp)):
            raise OutputError(f"{out}: cannot be written ({e.strerror})") from None
        raise
    except BaseException:
        _remove(tmp)
        remove_folders(made)
        raise
    if place.is_dir() and not tmp.is_dir():
        _remove(tmp)
        raise OutputError(f"{out}: is a folder, the output a file")
    if place.is_dir():
        shutil.rmtree(place)  # an earlier run's folder, checked above to hold nothing else
    os.replace(tmp, place)


@contextmanager
def committed_together():
    """For a command with several outputs, each an output_path opened inside this block: yields
    `commit`, to call as the block's last statement. From then until the block ends, SIGINT and
    SIGTERM wait (their handlers run after it), so no interrupt falls between one output replacing its
    target and the next: an interrupted command leaves all of its outputs, or none. (An OS error in a
    later rename, after the checks up front, would still leave the earlier ones replaced.)"""
    held, pending = {}, []

    def commit():
        if threading.current_thread() is not threading.main_thread():
            return  # (only the main thread can set handlers; signals interrupt only it)
        for signum in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(signum) is not None:  # None: a handler set from C (rclpy's), left alone
                held[signum] = signal.signal(signum, lambda n, _frame: pending.append(n))

    try:
        yield commit
    finally:
        for signum, handler in held.items():
            signal.signal(signum, handler)
        if pending:  # now to its own handler: KeyboardInterrupt, Terminated, or the default action
            signal.raise_signal(pending[0])


def _remove_stale_partials(place: Path) -> None:
    """Remove what runs killed outright (SIGKILL, power loss) left beside `place`: its temporaries
    `.<name>.partial-<pid><suffix>` whose process is gone. A live process's are left alone."""
    prefix, suffix = f".{place.name}.partial-", place.suffix
    try:
        entries = list(place.parent.iterdir())
    except OSError:
        return
    for e in entries:
        if not (e.name.startswith(prefix) and e.name.endswith(suffix)):
            continue
        pid = e.name[len(prefix):len(e.name) - len(suffix)]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            _remove(e)


def _alive(pid: int) -> bool:
    """Whether process `pid` exists (another user's, which signal 0 may not reach, counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists():
        p.unlink()
