"""The output folders of ``transdiff-infer``: what a frame's folder holds and how it is written all or nothing.

Everything is written into a hidden folder beside the destination and moved into place only once every file
succeeded: a failure leaves no partial output behind. A writer killed midway cannot remove its hidden folder; the
folder's name holds the writer's pid, so that the next run can tell it is stale (:func:`remove_stale_staging`).
The standard library only: the command line checks its ``--out`` with these before it loads a model.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
from contextlib import contextmanager
from pathlib import Path

OUTPUT_FORMATS = ("png", "exr", "npy", "ply", "uncertainty", "panel")
#: the top of the uncertainty colour scale (m): one scale for every frame, so pictures compare
UNCERTAINTY_MAX = 0.05
CAMERA_FRAME = "camera (OpenCV: x right, y down, z forward), metres"
FRAME_FILE = "frame.json"
#: a hidden staging folder: ``.<destination>.partial-<writer's pid>-<random hex>``
STAGING_NAME = re.compile(r"\..+\.partial-(?P<pid>[1-9][0-9]*)-[0-9a-f]{12}")


def _staging_path(final: Path) -> Path:
    return final.parent / f".{final.name}.partial-{os.getpid()}-{secrets.token_hex(6)}"


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def is_stale_staging(path: str | Path) -> bool:
    """Whether ``path`` is a staging folder whose writer is dead: nothing will finish or remove it."""
    path = Path(path)
    match = STAGING_NAME.fullmatch(path.name)
    return match is not None and path.is_dir() and not _process_alive(int(match["pid"]))


def remove_stale_staging(folder: str | Path) -> list[Path]:
    """Remove the staging folders that killed writers left in ``folder``; returns them."""
    folder = Path(folder)
    stale = [path for path in folder.iterdir() if is_stale_staging(path)] if folder.is_dir() else []
    for path in stale:
        shutil.rmtree(path, ignore_errors=True)
    return stale


def why_unwritable(folder: str | Path) -> str | None:
    """None when files can be made in ``folder`` (created with its parents if missing), else why not: a long run
    checks this first, or it would fail only at its first output."""
    folder = Path(folder).absolute()
    existing = next(path for path in (folder, *folder.parents) if path.exists())
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"{existing} is not writable by this user"
    return None


def why_not_replaceable(directory: str | Path) -> str | None:
    """None when ``directory`` is missing, empty, or holds one earlier frame's outputs and nothing else (its
    ``frame.json`` and the files that lists), which may be replaced whole; else why it may not: replacing must
    never delete a file that transdiff-infer did not write."""
    directory = Path(directory)
    if not directory.exists():
        return None
    if not directory.is_dir():
        return f"{directory} is a file, not an output folder"
    names = {path.name for path in directory.iterdir() if not is_stale_staging(path)}
    if not names:
        return None
    try:
        summary = json.loads((directory / FRAME_FILE).read_text())
        listed = set(summary["files"].values()) if summary["frame"] == CAMERA_FRAME else None
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
        listed = None
    if listed is None:
        return f"{directory} holds no {FRAME_FILE} of transdiff-infer's, so it is not an earlier output"
    unknown = sorted(names - listed - {FRAME_FILE})
    if unknown:
        return f"{directory} holds {', '.join(unknown)}, which its {FRAME_FILE} does not list"
    return None


@contextmanager
def staged_directory(final: str | Path, replace: bool = False):
    """Yield an empty hidden folder beside ``final``; when the block succeeds, it becomes ``final``, or its files
    move into an existing ``final``; with ``replace`` an earlier output in ``final`` (see
    :func:`why_not_replaceable`) is replaced whole, so that none of its files outlives it. Whatever happens, the
    hidden folder is gone afterwards."""
    final = Path(final)
    reason = why_not_replaceable(final) if replace else None
    if reason:
        raise FileExistsError(f"{reason}; not replacing it")
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = _staging_path(final)
    staging.mkdir()  # with the permissions the umask gives new folders, which mkdtemp's 0700 ignores
    try:
        yield staging
        if replace and final.is_dir() and any(final.iterdir()):
            previous = _staging_path(final)  # a stale staging folder if this process dies before removing it
            os.rename(final, previous)
            os.rename(staging, final)
            shutil.rmtree(previous, ignore_errors=True)
        elif not final.exists():
            os.rename(staging, final)
        else:
            for path in staging.iterdir():
                os.replace(path, final / path.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
