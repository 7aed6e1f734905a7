"""Output folders and files that never remove or replace what tiltcas did not write.

Every folder tiltcas writes into (``codegen --out``, ``atlas --out``, ``reproduce --out``,
the folder of ``simulate --plot``) carries a manifest, :data:`MANIFEST_NAME`, listing
the files tiltcas wrote there with their SHA-256. The rules:

* a folder may be written if it is absent, empty, or carries the manifest;
* any other folder needs ``force=True`` (``--force``), and even then only *new* names
  are written: a file that exists and is not in the manifest is never replaced, and
  nothing outside the manifest is ever deleted;
* a file in the manifest whose content was changed since tiltcas wrote it counts as the
  user's (replaced only with ``force=True``);
* every file is written to a temporary sibling and renamed into place
  (:func:`os.replace`), so it is complete or absent, and the manifest is updated last.

Checks run before any computation (:func:`prepare_dir`, :func:`check_file`) and raise
:class:`tiltcas.errors.OutputError` (CLI exit status 2).

A command whose work is long (``atlas``) also *claims* its folder before the work
(``prepare_dir(..., claim=True)``, :meth:`OutputDir.claim`): a lock file,
:data:`LOCK_NAME`, created with ``O_EXCL`` and naming the run's process. A second run
on the same folder is refused at once, naming the first run's PID, instead of flying
everything and then finding files it did not write. The lock is removed when the run
finishes (or fails); a lock left by a killed run is recognised (its ``flock`` is free
and its PID gone) and taken over.

Use from a command::

    out = prepare_dir(args.out, force=args.force, option="--out")   # before the work
    ...                                                              # the work
    out.write_text("summary.json", text)
    with out.writing("fig.png") as tmp:                              # a temporary path
        figure.savefig(tmp)
    out.finish()                                                     # writes the manifest
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

from tiltcas.errors import OutputError

__all__ = [
    "LOCK_NAME",
    "MANIFEST_NAME",
    "OutputDir",
    "prepare_dir",
    "check_file",
    "read_lock",
    "read_manifest",
    "write_file",
]

#: Name of the manifest tiltcas keeps in every folder it writes into.
MANIFEST_NAME = ".tiltcas-manifest.json"
#: Lock file of a run that is writing into a folder (:meth:`OutputDir.claim`).
LOCK_NAME = ".tiltcas-lock"
#: Older manifests that also mark a folder as tiltcas's (``codegen`` exports before 0.2).
LEGACY_MANIFESTS: tuple[str, ...] = ("tiltcas_export.json",)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(directory: str | Path) -> dict[str, str | None] | None:
    """Files tiltcas recorded in a folder, ``{name: sha256 or None}``; None if no manifest.

    A legacy ``tiltcas_export.json`` (a list of names, no digests) gives ``None`` digests.
    """
    d = Path(directory)
    m = d / MANIFEST_NAME
    if m.is_file():
        try:
            data = json.loads(m.read_text(encoding="utf-8"))
            files = data["files"]
            return {str(k): (None if v is None else str(v)) for k, v in files.items()}
        except (OSError, ValueError, KeyError, AttributeError, TypeError):
            raise OutputError(f"{m} is not a tiltcas manifest; remove it or choose another folder") from None
    for name in LEGACY_MANIFESTS:
        legacy = d / name
        if legacy.is_file():
            try:
                names = json.loads(legacy.read_text(encoding="utf-8"))["files"]
                return {str(n): None for n in names} | {name: None}
            except (OSError, ValueError, KeyError, TypeError):
                return {name: None}
    return None


def _check_path_text(path: str | Path, option: str) -> Path:
    text = os.fspath(path)
    if not str(text).strip():
        raise OutputError(f"{option} is empty: expected a path")
    if "\x00" in str(text):
        raise OutputError(f"{option} {text!r} contains a NUL character")
    try:
        return Path(text).expanduser()
    except RuntimeError:  # "~name" of no user on this machine (or no home folder at all)
        raise OutputError(f"{option} {text!r} starts with ~ but no such home folder exists") from None


def _writable_ancestor(p: Path, option: str) -> None:
    """The nearest existing ancestor of ``p`` is a folder this process can write into."""
    a = p.absolute()
    while not a.exists():
        if a.parent == a:
            break
        a = a.parent
    if not a.is_dir():
        raise OutputError(f"cannot write {option} {str(p)!r}: {a} is a file, not a folder")
    if not os.access(a, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {option} {str(p)!r}: no permission to write into {a}")
    # Permission bits do not tell everything (root, /proc, an immutable or read-only mounted
    # folder): create and remove one empty file there, so a path that cannot be written is
    # refused before the work, not after it.
    try:
        fd, probe = tempfile.mkstemp(prefix=".tiltcas-probe-", dir=a)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"cannot write {option} {str(p)!r}: {exc.strerror or exc} in {a}") from None


def _check_name_lengths(p: Path, option: str) -> None:
    """Every name of the path fits the file system's limit (255 bytes on most), before any work."""
    a = p.absolute()
    try:
        name_max = os.pathconf(next((q for q in a.parents if q.is_dir()), Path("/")), "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    for part in a.parts[1:]:
        n = len(os.fsencode(part))
        if n > name_max:
            short = part if len(part) <= 40 else part[:37] + "..."
            raise OutputError(
                f"cannot write {option}: the name {short!r} has {n} bytes, more than the {name_max} "
                "this file system allows; choose a shorter name"
            )


def _staging_prefix(pid: int) -> str:
    """Name prefix of a staging folder of process ``pid`` on this host."""
    host = "".join(c if c.isalnum() else "_" for c in socket.gethostname()) or "host"
    return f".tiltcas-partial-{host}-{pid}-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, OverflowError, ValueError):  # exists, or cannot tell: keep
        return True
    return True


#: A staging folder younger than this is never removed by another process: it may be in
#: the instant between its creation and its owner's lock.
_STAGING_GRACE_S = 60.0


def _lock_staging(path: Path) -> int | None:
    """Hold an exclusive ``flock`` on the staging folder for as long as its owner lives.

    The kernel releases it when the process ends, however it ends (SIGKILL included), and
    it is seen across PID namespaces (containers sharing a host name). None where the
    platform or file system has no ``flock`` (then the PID check alone decides).
    """
    try:
        import fcntl

        fd = os.open(path, os.O_RDONLY)
    except (ImportError, OSError):
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _owner_gone(path: Path, pid: int) -> bool:
    """Whether the process that made a staging folder has ended (its lock is free)."""
    try:
        import fcntl

        fd = os.open(path, os.O_RDONLY)
    except (ImportError, OSError):
        return not _pid_alive(pid)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False  # its owner holds the lock: alive, whatever its PID means here
    except OSError:  # no flock on this file system
        return not _pid_alive(pid)
    finally:
        os.close(fd)
    return True


def _remove_dead_staging(folder: Path) -> None:
    """Remove the staging folders in ``folder`` left by processes of this host that are gone.

    A folder is removed only if it is this host's (by name), older than a minute, and its
    owner's lock is free (or, without ``flock``, its PID is not running).
    """
    import time

    mine = _staging_prefix(0)[: -len("0-")]  # ".tiltcas-partial-<host>-"
    for path in folder.glob(mine + "*"):
        pid = path.name[len(mine) :].split("-", 1)[0]
        if not (pid.isdigit() and path.is_dir() and not path.is_symlink()):
            continue
        try:
            age = time.time() - path.stat().st_mtime
        except OSError:
            continue
        if age > _STAGING_GRACE_S and _owner_gone(path, int(pid)):
            for link in [p for p in path.rglob("*") if p.is_symlink()]:
                link.unlink()
            shutil.rmtree(path, ignore_errors=True)


def read_lock(directory: str | Path) -> dict | None:
    """The run holding ``directory`` (``pid``, ``host``, ``started``, ``command``), or None.

    None if there is no lock or if its run has ended (a lock left by a killed run: its
    ``flock`` is free and, on this host, its PID is not running).
    """
    path = Path(directory) / LOCK_NAME
    if not path.is_file() or path.is_symlink():
        return None
    info: dict = {}
    for _ in range(20):  # a lock just created may not hold its text yet (at most ~0.2 s)
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
            break
        except (OSError, ValueError):
            import time

            time.sleep(0.01)
    if not isinstance(info, dict):
        info = {}
    if not _lock_free(path):
        return info  # its run holds the flock: alive
    pid = info.get("pid")
    if isinstance(pid, int) and info.get("host") == socket.gethostname():
        return None if not _pid_alive(pid) else info
    try:  # no PID to check (text not written yet, or another host): only an old lock is dead
        import time

        old = time.time() - path.stat().st_mtime > _STAGING_GRACE_S
    except OSError:
        return None
    return None if old and "pid" not in info else info


def _lock_free(path: Path) -> bool:
    """Whether nobody holds an ``flock`` on ``path`` (True where there is no ``flock``)."""
    try:
        import fcntl

        fd = os.open(path, os.O_RDONLY)
    except (ImportError, OSError):
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:
        return True
    finally:
        os.close(fd)
    return True


def _in_use(option: str, path: Path, info: dict) -> OutputError:
    who = f"pid {info.get('pid', '?')}"
    if info.get("host") and info.get("host") != socket.gethostname():
        who += f" on {info['host']}"
    what = f" ({info['command']})" if info.get("command") else ""
    since = f", since {info['started']}" if info.get("started") else ""
    return OutputError(
        f"{option} {str(path)!r} is in use by another tiltcas run: {who}{what}{since}; wait for it "
        f"to end or choose another folder (its lock: {path / LOCK_NAME})"
    )


def _release_lock(fd: int, path: Path, created: Path | None) -> None:
    """Remove the lock ``path`` held through ``fd``; remove ``created`` if it is left empty."""
    with contextlib.suppress(OSError):
        os.unlink(path)
    with contextlib.suppress(OSError):
        os.close(fd)
    if created is not None:
        with contextlib.suppress(OSError):
            created.rmdir()  # only if empty: nothing was written


class OutputDir:
    """A folder checked for writing by :func:`prepare_dir`; write files through it.

    Attributes
    ----------
    path : pathlib.Path
        The folder (absolute; created on the first write).
    force : bool
        The folder was accepted although it holds files tiltcas did not write.
    written : dict
        Files written through this object, ``{name: sha256}``.
    """

    def __init__(self, path: Path, owned: dict[str, str | None], force: bool, option: str) -> None:
        self.path = path
        self.force = force
        self.option = option
        self._owned = dict(owned)
        self.written: dict[str, str] = {}
        self._lock = None  # weakref.finalize of the claim's lock (see claim)

    def claim(self, command: str = "") -> None:
        """Take the folder for this run: create :data:`LOCK_NAME` with ``O_EXCL``, before the work.

        The lock holds this process's PID, host, start time and ``command``, and an
        ``flock`` for as long as the process lives. It is removed by :meth:`finish` or
        :meth:`release`, and when this object is dropped or the interpreter exits (a
        command that fails). Creates the folder if needed (removed again, if still
        empty, when the lock is released).

        Raises
        ------
        OutputError
            If another run holds the folder: names its PID (and host), its command and
            when it started.
        """
        import time
        import weakref

        if self._lock is not None and self._lock.alive:
            return
        created = None
        if not self.path.exists():
            self.path.mkdir(parents=True, exist_ok=True)
            created = self.path
        lock = self.path / LOCK_NAME
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "command": command,
        }
        for _ in range(3):
            try:
                fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
            except FileExistsError:
                other = read_lock(self.path)
                if other is not None:
                    raise _in_use(self.option, self.path, other) from None
                with contextlib.suppress(OSError):  # a killed run's lock: take it over
                    os.unlink(lock)
                continue
            except OSError as exc:
                raise OutputError(
                    f"cannot write {self.option} {str(self.path)!r}: {exc.strerror or exc}"
                ) from None
            with contextlib.suppress(ImportError, OSError):
                import fcntl

                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.write(fd, (json.dumps(info) + "\n").encode())
            self._lock = weakref.finalize(self, _release_lock, fd, lock, created)
            return
        raise _in_use(self.option, self.path, read_lock(self.path) or {})

    def release(self) -> None:
        """Remove this run's lock (:meth:`claim`); nothing if it holds none."""
        if self._lock is not None:
            self._lock()

    def _target(self, name: str) -> Path:
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise OutputError(f"output name {name!r} must be a relative path inside {self.path}")
        return self.path / rel

    def check_name(self, name: str) -> Path:
        """Path of ``name`` in the folder; raise if writing it would replace a file not ours.

        Raises
        ------
        OutputError
            If the file exists and is not in the manifest (or was changed since tiltcas
            wrote it, unless ``force``).
        """
        target = self._target(name)
        key = Path(name).as_posix()
        if target.is_dir():
            raise OutputError(f"{target} is a folder; tiltcas will not replace it")
        if target.exists() and key not in self.written:
            if key not in self._owned:
                raise OutputError(
                    f"{target} exists and was not written by tiltcas; it is never replaced "
                    f"(move it or choose another {self.option})"
                )
            digest = self._owned[key]
            if digest is not None and not self.force and _sha256(target) != digest:
                raise OutputError(
                    f"{target} was changed since tiltcas wrote it; use --force to replace it "
                    f"or choose another {self.option}"
                )
        return target

    @contextlib.contextmanager
    def writing(self, name: str) -> Iterator[Path]:
        """Context giving a temporary path to write ``name`` to; renamed into place on success.

        The temporary file keeps the suffix of ``name`` (matplotlib picks the format by it).
        """
        target = self.check_name(name)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=target.suffix or ".tmp", dir=target.parent
        )
        os.close(fd)
        tmp_path = Path(tmp)
        try:
            yield tmp_path
            os.chmod(tmp_path, 0o644)
            os.replace(tmp_path, target)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp_path.unlink()
            raise
        self.written[Path(name).as_posix()] = _sha256(target)

    def write_text(self, name: str, text: str) -> Path:
        """Write a text file (UTF-8) atomically; return its path."""
        with self.writing(name) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return self._target(name)

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Write a binary file atomically; return its path."""
        with self.writing(name) as tmp:
            tmp.write_bytes(data)
        return self._target(name)

    def adopt(self, name: str) -> None:
        """Record a file written into the folder by other means (e.g. a code generator)."""
        self.written[Path(name).as_posix()] = _sha256(self._target(name))

    def owns(self, name: str) -> bool:
        """Whether ``name`` is in the folder's manifest or was written through this object."""
        key = Path(name).as_posix()
        return key in self._owned or key in self.written

    def record(self, name: str) -> None:
        """Record a file tiltcas keeps changing in place (a results store): no digest.

        Such a file counts as tiltcas's whatever its content (it is never replaced by a
        write through this object, only opened by its owner, e.g. :class:`tiltcas.sweep.store.ResultStore`).
        """
        self._target(name)
        self._owned[Path(name).as_posix()] = None

    def changed_files(self) -> list[str]:
        """Files of the manifest whose content differs from what tiltcas wrote (the user's now)."""
        return sorted(
            name
            for name, digest in self._owned.items()
            if digest is not None and self._target(name).is_file() and _sha256(self._target(name)) != digest
        )

    @contextlib.contextmanager
    def staging(self) -> Iterator[Path]:
        """A new private folder inside this one, for work whose file names are not known before.

        Write there, then :meth:`publish` the files into this folder; the staging folder
        (tiltcas's own, ``.tiltcas-partial-<host>-<pid>-*``) and whatever is left in it are
        removed on exit. A process killed outright (SIGKILL) cannot remove its own: the next
        staging folder made in this folder removes those of this host whose owner is gone
        (its ``flock`` on the folder released) and that are more than a minute old.
        Creates this folder if it does not exist.
        """
        self.path.mkdir(parents=True, exist_ok=True)
        _remove_dead_staging(self.path)
        tmp = Path(tempfile.mkdtemp(prefix=_staging_prefix(os.getpid()), dir=self.path))
        lock = _lock_staging(tmp)
        try:
            yield tmp
        finally:
            if lock is not None:
                os.close(lock)
            for link in [p for p in tmp.rglob("*") if p.is_symlink()]:
                link.unlink()  # never follow a link out of the staging folder
            shutil.rmtree(tmp, ignore_errors=True)

    def publish(self, staging: str | Path, skip: tuple[str, ...] = ()) -> list[str]:
        """Move every file of a staging folder (see :meth:`staging`) to the same name here.

        Each file goes through :meth:`check_name`: one that would replace a file tiltcas did
        not write (or changed by the user, without ``force``) stays in the staging folder and
        its name is returned. Symbolic links and the top-level names in ``skip`` are not moved.

        Returns
        -------
        list of str
            Names (relative, POSIX) that were not published.
        """
        root = Path(staging)
        refused: list[str] = []
        for path in sorted(root.rglob("*")):
            rel = path.relative_to(root)
            if rel.parts[0] in skip or path.is_symlink() or not path.is_file():
                continue
            if any(p.is_symlink() for p in path.parents if p != root and root in p.parents):
                continue
            name = rel.as_posix()
            try:
                target = self.check_name(name)
            except OutputError:
                refused.append(name)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, target)
            self.written[name] = _sha256(target)
        return refused

    def finish(self, remove_stale: bool = False) -> Path:
        """Write the manifest (old entries still present, plus every file written now).

        Parameters
        ----------
        remove_stale : bool
            Delete files of the previous manifest that were not written again, but only
            those whose content is still what tiltcas wrote (for folders that are one
            unit, like a C export).

        Returns
        -------
        pathlib.Path
            The manifest.
        """
        files: dict[str, str | None] = {}
        for name, digest in self._owned.items():
            if name in self.written or name == MANIFEST_NAME or not self._target(name).is_file():
                continue
            if remove_stale and digest is not None and _sha256(self._target(name)) == digest:
                self._target(name).unlink()
                continue
            files[name] = digest
        files.update(self.written)
        self.path.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"tool": "tiltcas", "files": dict(sorted(files.items()))}, indent=1) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=".tiltcas-manifest.", dir=self.path)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, self.path / MANIFEST_NAME)
        self._owned = dict(files)
        self.written = {}
        self.release()
        return self.path / MANIFEST_NAME


def prepare_dir(
    path: str | Path, force: bool = False, option: str = "--out", claim: str | None = None
) -> OutputDir:
    """Check, before any work, that tiltcas may write into the folder ``path``.

    Creates nothing. The folder may be absent (its nearest existing ancestor must be a
    writable folder), empty, or carry a tiltcas manifest; any other folder needs
    ``force`` (and even then no existing file that tiltcas did not write is replaced).

    Parameters
    ----------
    path : str or Path
        The folder.
    force : bool
        Accept a non-empty folder without a manifest (new names only).
    option : str
        Name of the option, for the messages.
    claim : str, optional
        Also take the folder for this run (:meth:`OutputDir.claim`, the lock names this
        command): a second run on it is refused now, not after its work. With a claim the
        folder is created.

    Returns
    -------
    OutputDir

    Raises
    ------
    OutputError
        If the path is empty, a file, not writable, a foreign folder without ``force``, or
        (whether claimed or not) a folder another run holds.
    """
    p = _check_path_text(path, option)
    a = p.absolute()
    _check_name_lengths(a, option)  # first: a name too long makes even exists() raise
    if a.exists() and not a.is_dir():
        raise OutputError(f"{option} {str(p)!r} is a file, not a folder")
    _writable_ancestor(a, option)
    owned: dict[str, str | None] = {}
    if a.is_dir():
        other = read_lock(a)
        if other is not None:
            raise _in_use(option, p, other)
        found = read_manifest(a)
        if found is not None:
            owned = found
        elif any(q.name != LOCK_NAME for q in a.iterdir()) and not force:  # a dead run's lock: ours
            raise OutputError(
                f"{option} {str(p)!r} is not empty and was not written by tiltcas (no {MANIFEST_NAME}); "
                "choose another folder, or --force to add files (nothing of yours is replaced)"
            )
    out = OutputDir(a, owned, force, option)
    if claim is not None:
        out.claim(claim)
    return out


def check_file(path: str | Path, option: str = "--plot") -> tuple[OutputDir, str]:
    """Check, before any work, that the single file ``path`` may be written.

    The file must be absent or recorded in its folder's manifest.

    Returns
    -------
    tuple
        ``(OutputDir of the folder, file name)``: write with ``out.writing(name)`` and
        call ``out.finish()``.

    Raises
    ------
    OutputError
        If the path is empty, a folder, unwritable, or an existing file tiltcas did not write.
    """
    p = _check_path_text(path, option)
    a = p.absolute()
    _check_name_lengths(a, option)  # first: a name too long makes even is_dir() raise
    if a.is_dir():
        raise OutputError(f"{option} {str(p)!r} is a folder, expected a file")
    owned = read_manifest(a.parent) if a.parent.is_dir() else None
    out = OutputDir(a.parent, owned or {}, False, option)
    _writable_ancestor(a.parent, option)
    out.check_name(a.name)
    return out, a.name


def write_file(path: str | Path, text: str, option: str = "--out") -> Path:
    """Check and write one text file with its folder's manifest (a small convenience)."""
    out, name = check_file(path, option)
    out.write_text(name, text)
    out.finish()
    return out.path / name
