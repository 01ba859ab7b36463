"""Folder saves that cannot lose a case, even killed at any instant (``kill -9``, power loss).

A case folder is replaced in steps (POSIX has no portable exchange of two folders):

1. the new case is complete in a temporary sibling ``.NAME.<pid>.<random>.tmp``; every file and
   folder in it is fsync'ed (``"synced"``);
2. the old case is renamed to ``.NAME.old-<pid>`` and the parent folder fsync'ed (``"old-moved"``);
3. the new case is renamed to ``NAME`` (``"new-moved"``) and the parent fsync'ed (``"parent-synced"``);
4. the old case is removed (``"old-removed"``).

Between 2 and 3 no case is at ``NAME``; the recovery (``recover_folder``, run by ``load_case``
when a case folder is missing and by every ``write_case`` before it writes) puts the old case
back: a ``.NAME.old-<pid>`` left by a process that is no longer running, with no ``NAME`` beside
it, is renamed back to ``NAME``; with ``NAME`` present (killed in step 4) it is removed, as are
temporary folders of dead processes. So after a kill and the next start, ``NAME`` holds either
the old case or the new one, complete.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path

STEPS = ("synced", "old-moved", "new-moved", "parent-synced", "old-removed")


def _no_step(step: str) -> None:
    pass


def fsync_tree(root: Path) -> None:
    """fsync every file and folder under ``root`` (files first, then their folders, then ``root``)."""
    for folder, _, files in os.walk(root, topdown=False):
        for name in files:
            _fsync(Path(folder) / name, os.O_RDONLY)
        _fsync(Path(folder), os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: Path) -> None:
    """fsync a folder (makes the renames in it durable)."""
    _fsync(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def temp_sibling_prefix(folder: Path) -> str:
    """The name prefix of a temporary sibling of ``folder`` made by this process (``mkdtemp(prefix=...)``)."""
    return f".{folder.name}.{os.getpid()}."


def replace_folder(tmp: Path, folder: Path, *, on_step: Callable[[str], None] = _no_step) -> None:
    """Move the complete folder ``tmp`` to ``folder``, replacing any folder there (module docstring).

    Args:
        tmp: a sibling of ``folder`` holding the new content.
        folder: the destination.
        on_step: called after each step with its name (``STEPS``); tests kill the process there.
    """
    parent = folder.parent
    fsync_tree(tmp)
    on_step("synced")
    if not folder.exists():
        os.rename(tmp, folder)
        on_step("new-moved")
        fsync_dir(parent)
        on_step("parent-synced")
        return
    old = parent / f".{folder.name}.old-{os.getpid()}"
    if old.exists():
        shutil.rmtree(old)
    os.rename(folder, old)
    fsync_dir(parent)
    on_step("old-moved")
    try:
        os.rename(tmp, folder)
    except BaseException:
        if not os.path.lexists(folder):
            os.rename(old, folder)  # the old case back where it was
        raise
    on_step("new-moved")
    fsync_dir(parent)
    on_step("parent-synced")
    shutil.rmtree(old, ignore_errors=True)
    on_step("old-removed")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # our own leftovers are from an earlier save of this process, finished or failed
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True
    return True


def recover_folder(folder: str | Path) -> str | None:
    """Finish or undo an interrupted ``replace_folder`` at ``folder``; what was done, or None.

    A left-over old case with no case at ``folder`` goes back to ``folder``; left-over old cases
    beside a case, and temporary folders, of processes no longer running are removed.
    """
    folder = Path(folder)
    parent = folder.parent
    if not parent.is_dir():
        return None
    pattern = re.compile(re.escape(f".{folder.name}.") + r"(?:old-(\d+)|(\d+)\..+\.tmp)$")
    olds, tmps = [], []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return None  # an unreadable parent: nothing we could restore there
    for entry in entries:
        match = pattern.match(entry.name)
        if match and match.group(1) and not _alive(int(match.group(1))):
            olds.append(entry)
        elif match and match.group(2) and not _alive(int(match.group(2))):
            tmps.append(entry)
    done = None
    if olds and not os.path.lexists(folder):
        restored = max(olds, key=lambda p: p.stat().st_mtime)
        os.rename(restored, folder)
        fsync_dir(parent)
        olds.remove(restored)
        done = f"{folder}: restored the case from {restored.name} (a save was interrupted)"
    for leftover in olds + tmps:
        shutil.rmtree(leftover, ignore_errors=True)
    return done
