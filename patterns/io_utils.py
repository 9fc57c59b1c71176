"""Safe file output: atomic writes (temp file + rename), no silent overwrites, append-only JSON-lines indexes."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from filelock import FileLock, Timeout

from .errors import DeepironError


class OutputExistsError(DeepironError, FileExistsError):
    """An output file exists and ``--force`` was not given."""

    def __init__(self, path):
        super().__init__(f"file {path}: output exists; pass --force to overwrite")


def check_output(path: str | os.PathLike, force: bool) -> Path:
    """Return ``path`` as a Path, raising :class:`OutputExistsError` if it exists and ``force`` is false."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` then atomically rename the temp file to ``path``.

    The temp file lives in the destination folder and keeps the destination's suffix, so writers that infer the format
    from the extension (trimesh, PIL) work. A failed write leaves any previous file untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    def w(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)

    return atomic_write(path, w)


def build_once(path: str | os.PathLike, build: Callable[[], object], *, load: Callable[[Path], object],
               save: Callable[[str, object], None], timeout: float = 1800.0):
    """The object cached at ``path``, else ``build()`` saved there atomically, built at most once across processes.

    A file lock (``path`` + ``.lock``, :mod:`filelock`) is held while building, so processes started together
    build once: the others wait, then load what was written. ``load(path)`` returns None for a file it cannot use
    (truncated, corrupted, stale): that file is rebuilt and replaced. Where no lock can be taken (a read-only
    folder) it builds without caching.

    Args:
        path: The cache file. build: Makes the object. load: Reads ``path``; None means "build again".
        save: ``save(tmp_path, obj)`` writes the object (``tmp_path`` keeps ``path``'s suffix).
        timeout: Seconds to wait for another process' build.
    """
    path = Path(path)

    def stamp():
        try:
            st = path.stat()
            return st.st_mtime_ns, st.st_size, st.st_ino
        except OSError:
            return None

    seen = stamp()
    if seen is not None:
        obj = load(path)
        if obj is not None:
            return obj
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(path) + ".lock", timeout=timeout)
        lock.acquire()
    except (OSError, Timeout):
        return build()
    try:
        now = stamp()
        if now is not None and now != seen:  # built by another process while this one waited
            obj = load(path)
            if obj is not None:
                return obj
        obj = build()
        try:
            atomic_write(path, lambda tmp: save(tmp, obj))
        except OSError:
            pass
        return obj
    finally:
        lock.release()


def claim_folder(meta_file: str | os.PathLike, meta: dict, *, version: str, what: str, error=None) -> None:
    """Write a resumable job's ``meta.json``, or check that the one there has the same settings and was written by
    the same ``version`` of the code (another version may drape, render or sample differently, so a resumed job
    would mix two versions' outputs in one folder).

    Values are compared after a JSON round trip (tuples become lists), so a job resumes with the settings it wrote.

    Raises:
        ``error`` (default :class:`DeepironError`) naming the folder and the differing settings or versions.
    """
    import json

    meta_file = Path(meta_file)
    norm = json.loads(json.dumps(meta))
    if meta_file.exists():
        old = json.loads(meta_file.read_text())
        keys = (set(norm) | set(old)) - {"code_version"}  # a setting the folder has and this job lacks differs too
        diff = {k: (old.get(k), norm.get(k)) for k in sorted(keys) if old.get(k) != norm.get(k)}
        if diff:
            raise (error or DeepironError)(f"folder {meta_file.parent} holds a {what} with other settings {diff}; "
                                           "use another --out")
        made = old.get("code_version")
        if made is not None and made != version:
            raise (error or DeepironError)(f"folder {meta_file.parent} holds a {what} made by version {made}, and this "
                                           f"is {version}: finish it with {made}, or use another --out")
    else:
        atomic_write_text(meta_file, json.dumps(dict(norm, code_version=version), indent=1) + "\n")


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The rows of an append-only JSON-lines index (``[]`` if there is none).

    Only the last line may be torn (a kill during an append leaves it without its newline): it is dropped, the job
    that wrote it redoes its work, and one line on stderr says so (:func:`patterns.progress.announce`). Any other
    line that is no JSON object means the file is damaged.

    Raises:
        DeepironError: naming the file and the line number of a bad line.
    """
    import json

    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.split("\n")
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError("not a JSON object")
        except ValueError as e:
            msg = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
            if i == len(lines) - 1:  # no newline after it: an append that was cut short
                from .progress import announce

                announce(f"file {path}: its last line (line {i + 1}) was cut short by a killed write; ignored (a "
                         "resumed job does its work again)")
                break
            raise DeepironError(f"file {path}, line {i + 1}: not a JSON row ({msg}); the file is damaged (only a "
                                "torn last line is skipped)") from None
        out.append(row)
    return out


def append_jsonl(path: str | os.PathLike, rows: list[dict]) -> None:
    """Append ``rows`` to a JSON-lines index under an exclusive lock (jobs of one folder, local or on a cluster,
    share it), synced to disk. A torn last line left by a killed append (:func:`read_jsonl`) is cut off first, so
    that the new rows start on a line of their own (a last row that is whole but lacks its newline gets one)."""
    import fcntl
    import json

    with open(path, "a+b") as fh:  # read too: the last line is looked at
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            end = fh.seek(0, os.SEEK_END)
            head = b""
            if end and os.pread(fh.fileno(), 1, end - 1) != b"\n":
                keep = end
                while keep > 0:  # back to the last newline
                    start = max(0, keep - 65536)
                    k = os.pread(fh.fileno(), keep - start, start).rfind(b"\n")
                    if k >= 0:
                        keep = start + k + 1
                        break
                    keep = start
                try:
                    json.loads(os.pread(fh.fileno(), end - keep, keep))
                    head = b"\n"
                except ValueError:
                    os.ftruncate(fh.fileno(), keep)
            fh.write(head + "".join(json.dumps(r) + "\n" for r in rows).encode())
            fh.flush()
            os.fsync(fh.fileno())
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
