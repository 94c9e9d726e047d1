"""Atomic, versioned results folders.

A results folder is written into a hidden temporary folder *beside* the target (same file
system), closed with a manifest (``manifest.json``: every file's name, size and SHA-256, the
package version and the folder format version), flushed to disk and only then put in place by
one ``rename``.  Replacing an existing folder (``overwrite=True``) swaps the two folders
atomically (Linux ``renameat2(RENAME_EXCHANGE)``) and then deletes the old one, figures and
all; where the exchange is not available, the old folder is first renamed aside, so a crash
between the two renames leaves the new folder complete beside its target and the old one
complete under a hidden name, never a mixture at the target.

:func:`check_output_folder` answers *before* any computation whether a folder can be
written (the parent is a file, a read-only or missing mount, a name too long, a non-empty
folder without ``overwrite``), so a long run is never lost to a bad path.
:func:`verify_manifest` is what :func:`mobius_formation.results.data.load_results` uses to refuse a
folder whose files do not belong together.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST",
    "ResultsFolderError",
    "ResultsMismatchError",
    "check_output_folder",
    "atomic_folder",
    "write_manifest",
    "verify_manifest",
    "interrupted_copies",
]

#: Version of the results-folder layout.  1: no manifest (before 0.2); 2: ``manifest.json``.
FORMAT_VERSION = 2
#: Name of the manifest file.
MANIFEST = "manifest.json"
#: The format tag in every manifest.
FORMAT_NAME = "mobius-formation results"
_TMP_TAG = ".tmp-"
_OLD_TAG = ".old-"


class ResultsFolderError(OSError):
    """A results folder cannot be written (or read): ``path`` and ``reason`` say why."""

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class ResultsMismatchError(ValueError):
    """The files of a results folder do not belong together; ``file`` names the culprit."""

    def __init__(self, file: str | Path, reason: str):
        self.file = Path(file)
        self.reason = reason
        super().__init__(f"{file}: {reason}")


# ---------------------------------------------------------------------------- pre-flight
def _name_max(existing: Path) -> int:
    try:
        return int(os.pathconf(existing, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def _nearest_existing(p: Path) -> Path:
    """The deepest existing entry on the way to ``p`` (``os.path`` calls: a name too long
    reads as missing instead of raising)."""
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _tmp_prefix(out: Path) -> str:
    return "." + out.name[:64]


def _is_results_folder(p: Path) -> bool:
    return (p / MANIFEST).is_file() or (p / "summary.json").is_file()


def check_output_folder(out_dir: str | Path, overwrite: bool = False) -> Path:
    """Check that ``out_dir`` can receive a results folder, before anything is computed.

    Parameters
    ----------
    out_dir : str or Path
        The target folder.  It may be missing (it and its missing parents are created when
        the results are written), empty, or, with ``overwrite``, a previous results folder.
    overwrite : bool
        Allow replacing an existing, non-empty results folder (as a whole).

    Returns
    -------
    Path
        The absolute target path.

    Raises
    ------
    ResultsFolderError
        Naming the path and the reason: a path component longer than the file system allows,
        the target or an ancestor is a file, the folder is not empty (without ``overwrite``),
        it is not a results folder (with ``overwrite``: only folders holding ``manifest.json``
        or ``summary.json`` are replaced), or no folder can be created where it would go
        (read-only file system, permission denied, ...; found by creating and removing a probe
        folder there).
    """
    out = Path(os.path.abspath(os.fspath(out_dir)))
    anc = _nearest_existing(out)
    limit = _name_max(anc if os.path.isdir(anc) else anc.parent)
    for part in (*out.parts[1:], _tmp_prefix(out) + _TMP_TAG + "x" * 8):
        if len(os.fsencode(part)) > limit:
            shown = part if len(part) <= 40 else part[:37] + "..."
            raise ResultsFolderError(
                out,
                f"the name {shown!r} is {len(os.fsencode(part))} bytes; this file system "
                f"allows {limit}",
            )
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ResultsFolderError(out, "exists and is not a folder")
        entries = sorted(e.name for e in out.iterdir())
        if entries and not overwrite:
            raise ResultsFolderError(
                out,
                f"is not empty ({len(entries)} entries, e.g. {entries[0]!r}); pass --overwrite "
                "(overwrite=True) to replace the whole folder, or choose another folder",
            )
        cwd = Path(os.getcwd())
        if entries and (cwd == out or out in cwd.parents):
            raise ResultsFolderError(
                out, "is the current folder (or contains it); refusing to replace it"
            )
        if entries and not _is_results_folder(out):
            raise ResultsFolderError(
                out,
                f"is not a results folder (no {MANIFEST} or summary.json); refusing to replace "
                "it even with overwrite",
            )
        anc = out.parent
    elif anc != out and not anc.is_dir():
        kind = "a broken link" if anc.is_symlink() else "a file"
        raise ResultsFolderError(out, f"{anc} is {kind}, not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=".mobius-probe-", dir=anc)
        os.rmdir(probe)
    except OSError as exc:
        raise ResultsFolderError(
            out, f"cannot create a folder in {anc}: {exc.strerror or exc}"
        ) from None
    return out


# ---------------------------------------------------------------------------- manifest
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems without fsync on directories
        pass
    finally:
        os.close(fd)


def write_manifest(folder: Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``manifest.json`` listing every file below ``folder`` (flushed to disk)."""
    from mobius_formation._version import __version__

    files = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != MANIFEST:
            _fsync(p)
            files[p.relative_to(folder).as_posix()] = {
                "bytes": p.stat().st_size,
                "sha256": _sha256(p),
            }
    man = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        **(extra or {}),
        "files": files,
    }
    path = folder / MANIFEST
    path.write_text(json.dumps(man, indent=2) + "\n")
    _fsync(path)
    return path


def verify_manifest(folder: str | Path, known: tuple[str, ...] = ()) -> dict[str, Any] | None:
    """Check that the files of ``folder`` are the ones its manifest lists.

    Parameters
    ----------
    folder : str or Path
    known : tuple of str
        File names a results folder may hold; any of them present but not in the manifest
        is refused (a file left from another run).

    Returns
    -------
    dict or None
        The manifest; ``None`` for a folder without one (format 1, written before manifests).

    Raises
    ------
    ResultsMismatchError
        Naming the first file that is missing, has another size or SHA-256, or is not listed;
        or the manifest itself when it is unreadable or of a newer format.
    """
    folder = Path(folder)
    mpath = folder / MANIFEST
    if not mpath.is_file():
        return None
    try:
        man = json.loads(mpath.read_text())
        files = man["files"]
        version = int(man["format_version"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ResultsMismatchError(mpath, f"unreadable manifest ({exc})") from None
    if version > FORMAT_VERSION:
        raise ResultsMismatchError(
            mpath,
            f"results format {version} (written by mobius-formation "
            f"{man.get('package_version')}) is newer than this version reads ({FORMAT_VERSION})",
        )
    for name, meta in files.items():
        p = folder / name
        if not p.is_file():
            raise ResultsMismatchError(p, f"listed in {MANIFEST} but missing")
        size = p.stat().st_size
        if size != meta.get("bytes"):
            raise ResultsMismatchError(
                p,
                f"{size} bytes, {MANIFEST} says {meta.get('bytes')}: the file is truncated or "
                "from another run; the folder's files do not belong together",
            )
        if _sha256(p) != meta.get("sha256"):
            raise ResultsMismatchError(
                p,
                f"SHA-256 differs from {MANIFEST}: the file was changed or comes from another "
                "run; the folder's files do not belong together",
            )
    for name in known:
        if name not in files and (folder / name).exists():
            raise ResultsMismatchError(
                folder / name, f"not listed in {MANIFEST}: left over from another run"
            )
    return man


def interrupted_copies(out_dir: str | Path) -> list[Path]:
    """Complete folders left beside ``out_dir`` by a writer killed while replacing it (new
    ``.<name>.tmp-*`` or old ``.<name>.old-*`` holding a manifest), newest first."""
    out = Path(os.path.abspath(os.fspath(out_dir)))
    if not out.parent.is_dir():
        return []
    prefix = _tmp_prefix(out)
    found = [
        p
        for p in out.parent.iterdir()
        if p.name.startswith((prefix + _TMP_TAG, prefix + _OLD_TAG)) and (p / MANIFEST).is_file()
    ]
    return sorted(found, key=lambda p: (p / MANIFEST).stat().st_mtime, reverse=True)


# ---------------------------------------------------------------------------- install
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2``); ``False`` where unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _install(tmp: Path, out: Path) -> None:
    """Put the complete folder ``tmp`` at ``out``, replacing whatever is there as a whole."""
    if not out.exists():
        os.rename(tmp, out)
    elif out.is_dir() and not any(out.iterdir()):
        os.rename(tmp, out)  # rename(2) replaces an empty folder
    elif _exchange(tmp, out):
        shutil.rmtree(tmp)  # ``tmp`` now holds the old folder
    else:
        old = Path(tempfile.mkdtemp(prefix=_tmp_prefix(out) + _OLD_TAG, dir=out.parent))
        os.rmdir(old)
        os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old)
    _fsync(out.parent)


@contextlib.contextmanager
def atomic_folder(
    out_dir: str | Path, overwrite: bool = False, manifest: dict[str, Any] | None = None
) -> Iterator[Path]:
    """Context manager: yields a temporary folder beside ``out_dir``; on success writes the
    manifest and puts the folder in place atomically; on any error (or interrupt) deletes
    it and leaves ``out_dir`` as it was.

    Parameters
    ----------
    out_dir : str or Path
        Target (checked with :func:`check_output_folder`).
    overwrite : bool
        Replace an existing results folder as a whole.
    manifest : dict, optional
        Extra entries for ``manifest.json`` (e.g. status, scenario).
    """
    out = check_output_folder(out_dir, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(out) + _TMP_TAG, dir=out.parent))
    try:
        yield tmp
        write_manifest(tmp, manifest)
        _fsync(tmp)
        _install(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
