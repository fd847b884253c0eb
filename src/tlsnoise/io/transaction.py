"""Transactional outputs: a run's files appear all together or not at all.

Two kinds of outputs:

* **Output folders** (``analyze``, ``demo``, ``report``): :class:`OutputFolder` stages every file of a
  run in a fresh hidden sibling folder ``.<name>.tlsnoise-new.<pid>.<token>`` and swaps it in as a whole
  when the run has succeeded (``renameat2(RENAME_EXCHANGE)`` on Linux: one atomic step; elsewhere two
  renames with the signals blocked between them).  The previous folder stays in place until the swap;
  an error, a signal or a full disk leaves exactly the previous folder.
* **File sets** (``simulate``, ``calibrate``, ``vcm``): :class:`OutputFiles` writes each file to a
  hidden sibling ``.<name>.tlsnoise-new.<pid>.<token>`` and renames them all, signals blocked, at the end.

Ownership.  Every folder tlsnoise writes into holds a manifest ``.tlsnoise-manifest.json`` with the
SHA-256 of each file tlsnoise wrote there.  An existing file that a run would replace or remove must be
listed there with its current hash (so it is a tlsnoise output nobody has edited since), otherwise the
run stops before any work unless ``force`` is given.  Files a run neither writes nor owns (the user's
own notes, the input scan) are carried into the new folder by hard link: never lost.

Stale temporaries of dead runs (``SIGKILL``, a power cut) are recognised by their name and the process
number in it and removed by the next run that writes beside them.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ..errors import TlsnoiseError

__all__ = [
    "MANIFEST",
    "OutputFiles",
    "OutputFolder",
    "default_permissions",
    "exclusive_run",
    "file_sha256",
    "is_owned",
    "listed_files",
    "owned_files",
    "remove_own_temporaries",
    "remove_stale",
    "temporary_name",
]

MANIFEST = ".tlsnoise-manifest.json"
_TMP = re.compile(r"^\.(?P<name>.+)\.tlsnoise-(?P<kind>new|old)\.(?P<pid>\d+)\.[0-9a-f]+$")
_LEGACY_TMP = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")  # temporaries of tlsnoise 0.1.0 (mkstemp)
STALE_AGE_S = 24 * 3600  # a temporary older than this is stale even if its process number is in use
MAX_CARRIED = 10_000  # an --out folder with more foreign files than this is refused
_PARENTS: set[str] = set()  # folders this process staged temporaries in


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_manifest(folder: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of the files tlsnoise wrote in ``folder`` (empty if none or unreadable)."""
    try:
        doc = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        files = doc["files"]
        return {str(k): str(v) for k, v in files.items()} if isinstance(files, dict) else {}
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return {}


def _write_manifest(folder: Path, files: dict[str, str]) -> None:
    from .._version import __version__
    from .atomic import atomic_write

    doc = {"schema": "tlsnoise.manifest/1", "written_by": f"tlsnoise {__version__}", "files": files}
    with atomic_write(folder / MANIFEST, "w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=1, sort_keys=True) + "\n")


def listed_files(folder: str | Path) -> set[str]:
    """Relative paths of the files the manifest of ``folder`` lists (present or not)."""
    return set(_read_manifest(Path(folder)))


def owned_files(folder: str | Path) -> set[str]:
    """Relative paths of the files in ``folder`` that tlsnoise wrote and nobody changed since."""
    folder = Path(folder)
    out = set()
    for rel, digest in _read_manifest(folder).items():
        p = folder / rel
        with contextlib.suppress(OSError):
            if p.is_file() and not p.is_symlink() and file_sha256(p) == digest:
                out.add(rel)
    return out


def is_owned(path: str | Path, levels: int = 4) -> bool:
    """True if ``path`` is listed, with its current hash, in the manifest of its folder or of one of
    the ``levels`` folders above it (an output folder's manifest covers its sub-folders)."""
    path = Path(os.path.abspath(path))
    if not path.is_file() or path.is_symlink():
        return False
    digest = None
    folder = path.parent
    for _ in range(levels):
        listed = _read_manifest(folder).get(path.relative_to(folder).as_posix())
        if listed is not None:
            digest = digest or file_sha256(path)
            return listed == digest
        if folder.parent == folder:
            break
        folder = folder.parent
    return False


def _pid_alive(pid: int, since: float | None = None) -> bool:
    """Process ``pid`` runs (and, with ``since``, has run since that time: a process started later
    holds a reused number).  A zombie (killed, not yet reaped) is not alive."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    start = _proc_start(pid)
    if start is None:
        return True  # no /proc: trust kill(0)
    state, started = start
    if state == "Z":
        return False
    return since is None or started <= since + 1.0


def _proc_start(pid: int) -> tuple[str, float] | None:
    """``(state, start time [s since the epoch])`` of a process from Linux's /proc, or None."""
    try:
        stat_ = Path(f"/proc/{pid}/stat").read_text()
        fields = stat_[stat_.rindex(")") + 2 :].split()  # after "pid (comm) "
        btime = next(
            float(ln.split()[1])
            for ln in Path("/proc/stat").read_text().splitlines()
            if ln.startswith("btime")
        )
        return fields[0], btime + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def note_parent(parent: str | Path) -> None:
    """Record that this process writes temporaries in ``parent`` (for :func:`remove_own_temporaries`)."""
    _PARENTS.add(os.path.abspath(parent))


def _temporaries(parent: str | Path) -> list[tuple[os.DirEntry, re.Match]]:
    """The tlsnoise temporaries in ``parent`` with their name's parts (none if it cannot be read)."""
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return []
    return [(e, m) for e in entries if (m := _TMP.match(e.name))]


def _remove(e: os.DirEntry) -> bool:
    """Remove a temporary file or folder; False if it could not be."""
    try:
        if e.is_dir(follow_symlinks=False):
            shutil.rmtree(e.path)
        else:
            os.unlink(e.path)
    except OSError:
        return False
    return True


def remove_own_temporaries() -> list[Path]:
    """Remove the staging temporaries (``tlsnoise-new``) of this process: the last step of a run forced
    to end (:mod:`tlsnoise.signals`).  A ``tlsnoise-old`` folder is left alone: between the two renames
    of a swap it holds the previous output."""
    pid = str(os.getpid())
    return [
        Path(e.path)
        for parent in list(_PARENTS)
        for e, m in _temporaries(parent)
        if m["pid"] == pid and m["kind"] == "new" and _remove(e)
    ]


def remove_stale(parent: str | Path, names: Iterable[str] | None = None) -> list[Path]:
    """Remove the temporaries of dead tlsnoise runs in ``parent`` (for ``names`` only, if given)."""
    wanted = None if names is None else set(names)
    removed = []
    now = time.time()
    for e, m in _temporaries(parent):
        if wanted is not None and m["name"] not in wanted:
            continue
        try:
            mtime = e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        old = now - mtime > STALE_AGE_S
        if _pid_alive(int(m["pid"]), since=mtime) and not old:
            continue
        if _remove(e):
            removed.append(Path(e.path))
    return removed


@contextlib.contextmanager
def exclusive_run(out: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on the output ``out`` while the block runs: a second run into the same
    ``out`` fails at once naming the first's process, instead of mixing its outputs with the first's.

    The lock is ``flock`` on a hidden file beside ``out`` (released by the kernel when the process
    ends, also on SIGKILL) and removed on leaving."""
    import fcntl

    out = Path(os.path.abspath(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    lock = out.parent / f".{out.name}.tlsnoise-lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise TlsnoiseError(
                f"another {what} is writing into it (process {holder}): wait for it to end, or choose "
                "another --out",
                path=out,
                field="out",
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino  # not a lock file removed meanwhile
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)


def default_permissions(path: str | Path) -> None:
    """Give a temporary file the permissions of an ordinary new file (0666 less the umask)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def temporary_name(name: str, kind: str = "new") -> str:
    """A hidden name beside ``path`` for a file written before it is renamed into place."""
    return f".{name}.tlsnoise-{kind}.{os.getpid()}.{secrets.token_hex(4)}"


@contextlib.contextmanager
def _signals_blocked() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back for a few renames (delivered right after)."""
    sigs = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2():  # pragma: no cover - depends on the C library
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_EXCHANGE = _renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically; False where the system cannot (then the caller renames twice)."""
    if _EXCHANGE is None:
        return False
    rc = _EXCHANGE(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the file system does not exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


def _files_under(folder: Path) -> list[str]:
    """Relative paths of every file (and symlink) below ``folder``, manifest excluded."""
    out = []
    for root, dirs, files in os.walk(folder):
        rel_root = Path(root).relative_to(folder)
        for d in list(dirs):
            if os.path.islink(os.path.join(root, d)):
                files.append(d)
                dirs.remove(d)
        dirs[:] = [d for d in dirs if not _is_temporary(d)]
        for f in files:
            rel = (rel_root / f).as_posix()
            if f != MANIFEST and not _is_temporary(f):
                out.append(rel)
    return sorted(out)


def _is_temporary(name: str) -> bool:
    """A temporary of a tlsnoise run (never carried into a new output folder)."""
    return bool(_TMP.match(name) or _LEGACY_TMP.match(name))


def _in_namespace(rel: str, namespace: Iterable[str]) -> bool:
    return any(rel == n or rel.startswith(n.rstrip("/") + "/") for n in namespace)


def _describe(rels: list[str]) -> str:
    return ", ".join(rels[:3]) + (f" and {len(rels) - 3} more" if len(rels) > 3 else "")


class OutputFolder:
    """Stage a run's outputs in a hidden sibling folder; swap it in as a whole on success.

    Parameters
    ----------
    out
        The output folder (created if missing; replaced as a whole when the run succeeds).
    namespace
        Relative paths (files or folders) this command writes.  Existing entries inside it are
        replaced or removed by the run, so they must be unchanged tlsnoise outputs unless ``force``.
        Everything else in ``out`` is carried into the new folder.
    force
        Replace foreign files in the namespace too.
    keep
        Files (e.g. the run's inputs) that must survive whatever the namespace says.

    Use as a context manager: the staging folder ``.path`` exists on entry (so an unwritable
    ``--out`` is an error before any work); on a normal exit it is committed, on an exception removed.
    """

    def __init__(
        self,
        out: str | Path,
        namespace: Iterable[str],
        force: bool = False,
        keep: Iterable[str | Path] = (),
    ) -> None:
        self.out = Path(out)
        self.namespace = tuple(namespace)
        self.force = force
        self.keep = [Path(k) for k in keep]
        self.path: Path | None = None  # the staging folder, from entering the context on
        self._check()

    # -------------------------------------------------------------------------------- checks
    def _check(self) -> None:
        out = self.out
        if out.is_symlink() or (out.exists() and not out.is_dir()):
            raise TlsnoiseError("exists and is not a folder; expected a folder for the outputs", path=out)
        absout = Path(os.path.abspath(out))
        if absout == Path(os.path.abspath(os.getcwd())) or os.path.ismount(absout):
            raise TlsnoiseError(
                "cannot be the current folder or a mount point (the output folder is replaced as a "
                "whole when the run succeeds); name a sub-folder",
                path=out,
                field="out",
            )
        parent = absout.parent
        if parent.exists() and not parent.is_dir():
            raise TlsnoiseError("the parent of the output folder is not a folder", path=parent, field="out")
        for k in self.keep:
            rel = self._rel(k)
            if rel is not None and rel in self.namespace:
                raise TlsnoiseError("the output folder would overwrite the input file", path=k, field="out")
        self._plan()

    def _rel(self, p: Path) -> str | None:
        try:
            return Path(os.path.abspath(p)).relative_to(os.path.abspath(self.out)).as_posix()
        except ValueError:
            return None

    def _plan(self) -> tuple[list[str], set[str]]:
        """``(carried, owned)``: existing files the run carries over (it neither writes nor may remove
        them), and the existing files tlsnoise wrote; raises if the run would replace foreign files."""
        if not self.out.is_dir():
            return [], set()
        existing = _files_under(self.out)
        owned = owned_files(self.out)
        keep = {self._rel(k) for k in self.keep}
        replaced = [r for r in existing if _in_namespace(r, self.namespace) and r not in keep]
        foreign = [r for r in replaced if r not in owned]
        if foreign and not self.force:
            raise TlsnoiseError(
                f"would replace files that tlsnoise did not write or that were changed since "
                f"({_describe(foreign)}); choose another --out or add --force",
                path=self.out,
                field="out",
            )
        carried = [r for r in existing if r not in replaced]
        if len(carried) > MAX_CARRIED:
            raise TlsnoiseError(
                f"holds {len(carried)} other files; the output folder is replaced as a whole: "
                "choose a new or empty --out",
                path=self.out,
                field="out",
            )
        return carried, owned

    # ----------------------------------------------------------------------------- staging
    def __enter__(self) -> OutputFolder:
        parent = Path(os.path.abspath(self.out)).parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            remove_stale(parent, [self.out.name])
            note_parent(parent)
            self.path = parent / temporary_name(self.out.name)
            self.path.mkdir()
        except OSError as exc:  # named by --out, not by the hidden staging folder beside it
            raise TlsnoiseError(
                f"cannot create the output folder ({exc.strerror or exc}); expected a writable place",
                path=self.out,
                field="out",
            ) from None
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            try:
                self.commit()
            except BaseException:
                self.abort()
                raise
        else:
            self.abort()

    def final(self, p: str | Path) -> Path:
        """Where a file written to the staging folder lives once the folder is committed."""
        p = Path(p)
        if self.path is not None:
            with contextlib.suppress(ValueError):
                return self.out / p.relative_to(self.path)
        return p

    def abort(self) -> None:
        """Remove the staging folder (the previous output folder is untouched)."""
        if self.path is not None and self.path.exists():
            shutil.rmtree(self.path, ignore_errors=True)

    def commit(self) -> None:
        """Carry the files to keep, write the manifest, and swap the staging folder in."""
        assert self.path is not None
        stage = self.path
        written = _files_under(stage)
        carried, owned = self._plan()  # again: the folder may have changed during the run
        for rel in carried:
            if rel in written:
                continue
            src, dst = self.out / rel, stage / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            if src.is_symlink():
                os.symlink(os.readlink(src), dst)
            else:
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
        files = {rel: file_sha256(stage / rel) for rel in written}
        old = _read_manifest(self.out) if owned else {}
        files.update({rel: old[rel] for rel in carried if rel in owned and rel not in files})
        _write_manifest(stage, files)
        with _signals_blocked():
            if not self.out.exists():
                os.rename(stage, self.out)
                return
            if _exchange(stage, self.out):
                old_path = stage  # now holds the previous folder
            else:
                old_path = stage.with_name(temporary_name(self.out.name, "old"))
                os.rename(self.out, old_path)
                os.rename(stage, self.out)
        shutil.rmtree(old_path, ignore_errors=True)


class OutputFiles:
    """Write a set of files beside each other; rename them all into place at the end.

    ``targets`` are the final paths.  An existing target must be an unchanged tlsnoise output (listed
    in its folder's manifest) unless ``force``.  Inside the context, write to :meth:`tmp` of each
    target; on a normal exit every temporary is renamed onto its target (signals blocked) and the
    folder's manifest updated; on an exception the temporaries are removed.
    """

    def __init__(self, targets: Iterable[str | Path], force: bool = False) -> None:
        self.targets = [Path(t) for t in targets]
        self.force = force
        self._tmp: dict[Path, Path] = {}
        for t in self.targets:
            if t.is_dir():
                raise TlsnoiseError("is a folder; expected a file name for the output", path=t, field="out")
            if t.parent.exists() and not t.parent.is_dir():
                raise TlsnoiseError("the parent of the output is not a folder", path=t.parent, field="out")
        if not force:
            foreign = [t for t in self.targets if t.exists() and not is_owned(t)]
            if foreign:
                raise TlsnoiseError(
                    "exists and was not written by tlsnoise (or was changed since); choose another name "
                    "or add --force",
                    path=foreign[0],
                    field="out",
                )

    def tmp(self, target: str | Path) -> Path:
        """The temporary path to write ``target`` to."""
        return self._tmp[Path(target)]

    def __enter__(self) -> OutputFiles:
        for t in self.targets:
            t.parent.mkdir(parents=True, exist_ok=True)
            remove_stale(t.parent, [t.name])
            note_parent(t.parent)
            self._tmp[t] = t.parent / temporary_name(t.name)
        # an unwritable folder is an error now, before any work
        for tmp in self._tmp.values():
            tmp.touch()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self._cleanup()
            return
        try:
            digests = {}
            for t, tmp in self._tmp.items():
                default_permissions(tmp)
                digests[t] = file_sha256(tmp)
            with _signals_blocked():
                for t, tmp in self._tmp.items():
                    os.replace(tmp, t)
                by_parent: dict[Path, dict[str, str]] = {}
                for t, d in digests.items():
                    by_parent.setdefault(t.parent, {})[t.name] = d
                for parent, new in by_parent.items():
                    man = _read_manifest(parent)
                    man.update(new)
                    _write_manifest(parent, man)
        except BaseException:
            self._cleanup()
            raise

    def _cleanup(self) -> None:
        for tmp in self._tmp.values():
            with contextlib.suppress(OSError):
                os.unlink(tmp)
