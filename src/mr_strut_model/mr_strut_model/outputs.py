"""Where the workbench's commands write: one discipline for every output (docs/workbench.md, "outputs are
written atomically, never half, never over an input, an existing file or a non-empty directory").

* An output is created new: it is written into a temporary beside the target (a hidden
  ``.NAME.tmp-XXXX`` file, or a hidden directory holding the new ``NAME``) and renamed into place
  only when complete, so an interrupted or failed command leaves either the complete output or
  nothing.  Files and directories get the user's umask (``0666`` / ``0777`` masked), as ``open``
  and ``mkdir`` would give them.
* Never over an input of the same run: the target is compared with every input by resolved path
  and by inode (hard links), and may not lie inside an input bag directory nor hold an input.
* Never over an existing file or a non-empty directory, unless ``force``; and then only over the
  command's own earlier output, unchanged since it was written: a directory the command makes
  holds a manifest (``.mr-strut-output.json``: the command and the SHA-256 of every file it
  wrote; ``simulate``'s bags too, beside their ``custom_data`` generator), a single file it writes
  has one beside it (``.NAME.mr-strut-output.json``: the command and the file's SHA-256).
  Anything else (a file with no manifest, a file changed, added or replaced by a link since) is
  refused with the reason, ``--force`` or not.  A directory the command makes holds nothing but
  its output.
* Outputs are regular files and directories: a device, a FIFO or a socket at the target is
  refused before anything is opened (``/dev/full`` is not written to, a FIFO is not waited on).

The command line plans its outputs before any long work (:func:`plan`: refused at once, not after
a fit); the writers (:func:`write_text`, :func:`stage_directory`) follow the plan registered for
their target, or the default one (create new, no ``--force``) when there is none.  A plan may be
``deferred``: the writer then leaves its complete temporary in place and the command line renames
it only once the command has succeeded (:func:`commit_pending`), so a command that fails after
writing leaves nothing behind.  Every problem is an :class:`OutputError`, one line naming the path.

Signals: :func:`install_signal_handlers` turns SIGINT and SIGTERM into :class:`Interrupted`
(a ``KeyboardInterrupt``), so the temporaries are removed on the way out; a signal that arrives
while an output is being renamed into place is held until the rename is done.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

MARKER_FILE = ".mr-strut-output.json"
MANIFEST_MAX_BYTES = 1 << 24  # a manifest larger than this is not one the commands wrote
BAG_SUFFIXES = (".mcap", ".db3")
RUN_SUFFIXES = (".csv",) + BAG_SUFFIXES

#: "is this existing path the command's own earlier output?": None if it is, else the reason not
Owner = Callable[[Path], "str | None"]


class OutputError(ValueError):
    """An output that cannot be written; one line naming the path and the reason."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


# -- the user's umask ---------------------------------------------------------------------------
def umask() -> int:
    """The process's umask (from /proc where it is shown, else read by setting it back)."""
    with suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    old = os.umask(0o022)
    os.umask(old)
    return old


def file_mode() -> int:
    return 0o666 & ~umask()


def dir_mode() -> int:
    return 0o777 & ~umask()


# -- signals ------------------------------------------------------------------------------------
_held = 0  # depth of hold_signals() blocks
_pending_signal: int | None = None
_swallowed_signal: int | None = None  # raised where Python ignores exceptions (a __del__, a weakref callback)


_last_signal: int | None = None   # the last SIGINT/SIGTERM received, whatever became of its exception


def signal_received() -> int | None:
    """The last SIGINT or SIGTERM the handlers received (None: none).  An extension module that
    is initialising when one lands turns its exception into ImportError; this says what it was."""
    return _last_signal


def forget_signal() -> None:
    """A command begins: no signal received yet (:func:`signal_received` answers for it alone)."""
    global _last_signal
    _last_signal = None


def _on_signal(signum: int, frame: FrameType | None) -> None:
    global _pending_signal, _last_signal
    _last_signal = signum
    if _held:
        _pending_signal = signum
        return
    raise Interrupted(signum)


def _unraisable(previous: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """An :class:`Interrupted` that Python had to ignore (it was raised inside a finaliser) is
    kept, not printed: :func:`raise_if_swallowed` raises it again where it can end the command."""
    def hook(info: Any) -> None:
        global _swallowed_signal
        if isinstance(info.exc_value, Interrupted):
            _swallowed_signal = info.exc_value.signum
            return
        previous(info)

    return hook


def raise_if_swallowed() -> None:
    """Raise the :class:`Interrupted` a finaliser swallowed, if one did."""
    global _swallowed_signal
    if _swallowed_signal is not None:
        signum, _swallowed_signal = _swallowed_signal, None
        raise Interrupted(signum)


def install_signal_handlers() -> Callable[[], None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` (main thread only; elsewhere nothing is
    changed).  Returns the function that puts the previous handlers back."""
    import sys

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable(previous_hook)

    def restore() -> None:
        for s, h in previous.items():
            signal.signal(s, h)
        sys.unraisablehook = previous_hook

    return restore


@contextmanager
def signals_ignored() -> Iterator[None]:
    """A signal arriving inside the block is dropped (the command is already on its way out:
    cleaning up, or saying why)."""
    global _held, _pending_signal, _swallowed_signal
    _held += 1
    try:
        yield
    finally:
        _held -= 1
        if not _held:
            _pending_signal = None
            _swallowed_signal = None


@contextmanager
def hold_signals() -> Iterator[None]:
    """A signal arriving inside the block is raised when the block ends (renames into place are
    not cut in half)."""
    global _held, _pending_signal
    raise_if_swallowed()
    _held += 1
    try:
        yield
    finally:
        _held -= 1
        if not _held and _pending_signal is not None:
            signum, _pending_signal = _pending_signal, None
            raise Interrupted(signum)


# -- paths --------------------------------------------------------------------------------------
def _fault(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def resolved(path: str | os.PathLike[str]) -> Path:
    """The absolute path with symlinks followed (as far as they exist); OutputError on a loop."""
    try:
        return Path(os.path.realpath(Path(path).expanduser(), strict=False))
    except (OSError, RuntimeError) as exc:
        reason = _fault(exc) if isinstance(exc, OSError) else "symlink loop"
        raise OutputError(f"{path}: {reason}") from None


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


@dataclass(frozen=True)
class _Input:
    path: Path  # resolved
    tree: bool  # a bag directory: nothing may be written inside it either
    named: str  # as the user named it


def input_sources(paths: Iterable[str | os.PathLike[str]]) -> list[_Input]:
    """What the commands read under ``paths``: each file, each bag directory, and the runs under
    a directory (CSV files, bag files, bag directories), as the loader finds them."""
    out: list[_Input] = []
    seen: set[Path] = set()  # directories walked (a symlink back up is walked once)

    def walk(p: Path, named: str, depth: int) -> None:
        if depth > 40:
            return
        if _is_bag_dir(p):
            out.append(_Input(resolved(p), True, named))
        elif p.is_dir():
            r = resolved(p)
            if r in seen:
                return
            seen.add(r)
            out.append(_Input(r, False, named))
            with suppress(OSError):
                for child in sorted(p.iterdir()):
                    if child.name.startswith("."):
                        continue
                    if child.is_dir() or child.suffix.lower() in RUN_SUFFIXES:
                        walk(child, str(child), depth + 1)
        elif p.exists():
            r = resolved(p)
            out.append(_Input(r, False, named))
            if r.suffix.lower() in BAG_SUFFIXES and _is_bag_dir(r.parent):
                out.append(_Input(r.parent, True, str(Path(named).parent)))

    for p in paths:
        if p is None or str(p) == "":
            continue
        walk(Path(p), str(p), 0)
    return out


def _input_conflict(target: Path, named: str, inputs: list[_Input]) -> str | None:
    for src in inputs:
        if target == src.path or (target.exists() and _same_file(target, src.path)):
            return f"{named}: is an input of this run ({src.named}); refusing to write over it"
        if src.tree and _inside(target, src.path):
            return f"{named}: is inside the input bag {src.named}; refusing to write into it"
        if target in src.path.parents:
            return f"{named}: holds the input {src.named}; refusing to write over it"
    return None


# -- recognising a command's own earlier output --------------------------------------------------
def _kind_of(mode: int) -> str:
    for test, name in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symlink"),
                       (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a regular file"


def not_regular(path: str | os.PathLike[str], *, follow: bool = True) -> str | None:
    """What ``path`` is when it exists and is neither a regular file nor a directory (``a FIFO``,
    ``a character device``, ...), else None.  Nothing is opened: a FIFO is not waited on."""
    try:
        mode = (os.stat if follow else os.lstat)(path).st_mode
    except OSError:
        return None
    return None if stat.S_ISREG(mode) or stat.S_ISDIR(mode) else _kind_of(mode)


def sha256_of(path: Path) -> str | None:
    """The SHA-256 (hex) of a regular file, not following a symlink; None for anything else."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        h = hashlib.sha256()
        while chunk := os.read(fd, 1 << 20):
            h.update(chunk)
        return h.hexdigest()
    except OSError:
        return None
    finally:
        os.close(fd)


def _read_small_json(path: Path) -> Any:
    """A JSON manifest as written by this module: a small regular file (never a device or FIFO)."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MANIFEST_MAX_BYTES:
            return None
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def read_marker(directory: Path) -> dict[str, Any] | None:
    data = _read_small_json(directory / MARKER_FILE)
    return data if isinstance(data, dict) else None


def _entries(directory: Path) -> Iterator[tuple[str, os.stat_result]]:
    """(relative path, lstat) of everything under ``directory``, symlinks not followed."""
    for root, dirs, files in os.walk(directory, followlinks=False):
        for name in sorted(dirs + files):
            p = Path(root) / name
            try:
                st = os.lstat(p)
            except OSError:
                continue
            yield str(p.relative_to(directory)), st


def _all_files(directory: Path) -> list[str]:
    return sorted(rel for rel, st in _entries(directory) if not stat.S_ISDIR(st.st_mode))


def manifest_of(directory: Path) -> dict[str, str]:
    """{relative path: SHA-256} of every file under ``directory`` but its manifest."""
    return {rel: sha256_of(directory / rel) or "" for rel in _all_files(directory) if rel != MARKER_FILE}


def write_marker(directory: Path, command: str) -> None:
    """Write the manifest of a complete output directory: the command and every file's SHA-256
    (what ``--force`` checks before it replaces the directory)."""
    path = directory / MARKER_FILE
    path.write_text(json.dumps({"written_by": command, "files": manifest_of(directory)}, indent=1) + "\n",
                    encoding="utf-8")
    os.chmod(path, file_mode())


def owned_by_marker(command: str) -> Owner:
    """A directory this command made, unchanged since: its manifest names the command, and every
    file under it is one the manifest lists, a regular file with the SHA-256 it had when written
    (a file the command wrote may since have been removed: nothing of the user's is lost)."""
    def owner(path: Path) -> str | None:
        marker = read_marker(path)
        if marker is None or marker.get("written_by") != command:
            return f"not {command}'s output (no {MARKER_FILE} of it)"
        listed = marker.get("files")
        if not isinstance(listed, dict):
            return f"not {command}'s output as this version writes it (its {MARKER_FILE} has no checksums)"
        for rel, st in _entries(path):
            if rel == MARKER_FILE or stat.S_ISDIR(st.st_mode):  # (its files are checked)
                continue
            if rel not in listed:
                return f"holds {rel}, which {command} did not write"
            if not stat.S_ISREG(st.st_mode):
                return f"holds {rel}, now {_kind_of(st.st_mode)}, not the file {command} wrote"
            if sha256_of(path / rel) != listed[rel]:
                return f"holds {rel}, changed since {command} wrote it"
        return None

    return owner


def sidecar_of(path: Path) -> Path:
    """The manifest of a single-file output: a hidden ``.NAME.mr-strut-output.json`` beside it."""
    return path.parent / f".{path.name}{MARKER_FILE}"


def owned_file(command: str) -> Owner:
    """A file this command wrote, unchanged since: the manifest beside it names the command, the
    file and its SHA-256 (the file's own bytes are read only to hash them: a CSV or JSON a user
    wrote with the same header or keys is not taken for the command's)."""
    def owner(path: Path) -> str | None:
        side = _read_small_json(sidecar_of(path))
        if not isinstance(side, dict) or side.get("written_by") != command or side.get("file") != path.name:
            return f"not {command}'s output (no {sidecar_of(path).name} of it beside it)"
        digest = sha256_of(path)
        if digest is None:
            return f"not {command}'s output (not a regular file)"
        if digest != side.get("sha256"):
            return f"changed since {command} wrote it (its SHA-256 differs from {sidecar_of(path).name})"
        return None

    return owner


def bag_generator(bag_dir: Path) -> tuple[str | None, list[str]]:
    """(custom_data 'generator', the storage files metadata.yaml lists) of a bag directory."""
    import yaml

    try:
        doc = yaml.safe_load((bag_dir / "metadata.yaml").read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
    except (OSError, ValueError, TypeError, KeyError, yaml.YAMLError):
        return None, []
    custom = info.get("custom_data") or {}
    gen = custom.get("generator") if isinstance(custom, dict) else None
    files = [str(f) for f in info.get("relative_file_paths") or ()]
    return (str(gen) if gen is not None else None), files


def owned_bag(generator_prefix: str, manifest: str | None = None) -> Owner:
    """A bag whose custom_data generator starts with ``generator_prefix``, holding only its files;
    with ``manifest`` (the command's name) also unchanged since, by the manifest inside it."""
    checksums = owned_by_marker(manifest) if manifest is not None else None

    def owner(path: Path) -> str | None:
        if not _is_bag_dir(path):
            return "not a bag directory"
        gen, files = bag_generator(path)
        if gen is None or not gen.startswith(generator_prefix):
            return f"a bag not written by {generator_prefix} (generator {gen or 'unknown'})"
        ours = set(files) | {"metadata.yaml"} | ({MARKER_FILE} if manifest is not None else set())
        extra = [f for f in _all_files(path) if f not in ours]
        if extra:
            return f"holds {extra[0]}, which is not part of the bag"
        return checksums(path) if checksums is not None else None

    return owner


def owned_bag_directory(generator_prefix: str) -> Owner:
    """A directory of bags (a campaign), each written by ``generator_prefix``."""
    one = owned_bag(generator_prefix)

    def owner(path: Path) -> str | None:
        for child in sorted(path.iterdir()):
            if not child.is_dir():
                return f"holds {child.name}, which is not a bag of {generator_prefix}"
            why = one(child)
            if why is not None:
                return f"{child.name}: {why}"
        return None

    return owner


# -- plans --------------------------------------------------------------------------------------
@dataclass
class Plan:
    """Where one output goes and on what terms (see the module docstring)."""

    path: Path  # as named (absolute)
    kind: str  # "file" | "dir"
    force: bool = False
    owner: Owner | None = None
    inputs: list[_Input] = field(default_factory=list)
    deferred: bool = False
    command: str = "mr-strut"
    named: str = ""  # as the user named it (for messages)
    manifest: bool = False  # a command's file output: its manifest is written beside it

    @property
    def key(self) -> Path:
        return resolved(self.path)


_plans: dict[Path, Plan] = {}
_pending: list[Any] = []  # complete deferred files and open staged directories, in order
_lock = threading.Lock()


def check(p: Plan) -> None:
    """Refuse (OutputError) what the plan may not write over; nothing is written."""
    named = p.named
    if not p.named or p.path.name in ("", ".", ".."):
        raise OutputError(f"{named}: name a new {'file' if p.kind == 'file' else 'directory'}")
    target = p.key
    why = _input_conflict(target, named, p.inputs)
    if why:
        raise OutputError(why)
    # the nearest existing ancestor must be a directory
    for anc in Path(os.path.expanduser(p.named)).parents:
        if anc.exists():
            if not anc.is_dir():
                raise OutputError(f"{named}: {anc} is a file, not a directory")
            break
    try:
        cwd = Path.cwd().resolve()
    except OSError:
        cwd = None
    if p.kind == "dir" and cwd is not None and _inside(cwd, target):
        raise OutputError(f"{named}: is the current directory (or holds it); name a new directory")
    try:
        st_exists = os.path.lexists(p.path)
    except OSError as exc:
        raise OutputError(f"{named}: {_fault(exc)}") from None
    if not st_exists:
        return
    odd = not_regular(p.path)
    if odd is not None:  # /dev/full, a link to /dev/zero, a FIFO, a socket: never opened
        raise OutputError(f"{named}: is {odd}; an output is a regular file or a directory, even with --force")
    try:
        is_dir = p.path.is_dir()
    except OSError as exc:
        raise OutputError(f"{named}: {_fault(exc)}") from None
    if p.kind == "file":
        if is_dir:
            raise OutputError(f"{named}: is a directory; name a file")
    else:
        if not is_dir:
            raise OutputError(f"{named}: exists and is not a directory; refusing to overwrite it")
        try:
            if not any(p.path.iterdir()):
                return
        except OSError as exc:
            raise OutputError(f"{named}: {_fault(exc)}") from None
    if not p.force:
        what = "exists" if p.kind == "file" else "exists and is not empty"
        raise OutputError(f"{named}: {what}; refusing to overwrite (--force replaces only {p.command}'s own "
                          "earlier output)")
    why = p.owner(p.path) if p.owner is not None else f"not {p.command}'s output"
    if why:
        raise OutputError(f"{named}: exists and is {why}; not replaced, even with --force"
                          if why.startswith("not ") else f"{named}: {why}; not replaced, even with --force")


def plan(path: str | os.PathLike[str], kind: str, *, inputs: Iterable[str | os.PathLike[str]] = (),
         force: bool = False, owner: Owner | None = None, deferred: bool = False,
         command: str = "mr-strut") -> Plan:
    """Check an output now and register the terms its writer will follow; returns the plan."""
    if kind not in ("file", "dir"):
        raise ValueError(kind)
    p = Plan(Path(os.path.abspath(Path(path).expanduser())), kind, force, owner, input_sources(inputs), deferred,
             command, str(path), manifest=True)
    check(p)
    _plans[p.key] = p
    return p


def forget_plans() -> None:
    _plans.clear()


def _plan_for(path: str | os.PathLike[str], kind: str, owner: Owner | None, command: str,
              replace: bool = False) -> Plan:
    p = _plans.get(resolved(path))
    if p is None or p.kind != kind:
        if replace:  # a library caller that owns the path: an existing file of it is replaced
            owner = _anything
        p = Plan(Path(os.path.abspath(Path(path).expanduser())), kind, replace, owner, [], False, command, str(path))
    elif p.owner is None:
        p.owner = owner
    return p


def _anything(path: Path) -> str | None:
    return None


def _mkparents(p: Plan) -> list[Path]:
    """Create the output's missing parent directories; returns them, deepest first (a failed
    command removes them again: it leaves nothing, not even an empty directory)."""
    missing = [d for d in [p.path.parent, *p.path.parent.parents] if not d.exists()]
    try:
        p.path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{p.named}: cannot create its directory: {_fault(exc)}") from None
    return missing


def _remove_empty(dirs: list[Path]) -> None:
    for d in dirs:  # deepest first
        with suppress(OSError):
            d.rmdir()


# -- files --------------------------------------------------------------------------------------
def _write_sidecar(p: Plan, digest: str) -> None:
    """The manifest beside a command's file output (after the file: a manifest that is missing or
    stale refuses a later --force, it never lets one replace a file the command did not write)."""
    side = sidecar_of(p.path)
    text = json.dumps({"written_by": p.command, "file": p.path.name, "sha256": digest}, indent=1) + "\n"
    if not_regular(side, follow=False) is not None:
        return  # not ours to replace (a link, a FIFO): the output is simply not --force-replaceable
    try:
        fd, tmp = tempfile.mkstemp(prefix=f"{side.name}.tmp-", dir=p.path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                os.fchmod(fh.fileno(), file_mode())
                fh.write(text)
            os.replace(tmp, side)
        except BaseException:
            with suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError:
        pass  # the output stands; without its manifest, --force will not replace it


@dataclass
class _StagedFile:
    plan: Plan
    tmp: Path
    done: bool = False
    parents: list[Path] = field(default_factory=list)  # created for it
    digest: str = ""

    def commit(self) -> None:
        p = self.plan
        with hold_signals():
            check(p)  # again: the target may have appeared while the command ran
            if p.manifest and os.path.lexists(p.path):
                with suppress(OSError):  # the old manifest goes first: never one that vouches for
                    os.unlink(sidecar_of(p.path))  # a file half replaced
            try:
                if os.path.lexists(p.path):
                    os.replace(self.tmp, p.path)  # only with --force, over its own output (checked)
                else:
                    try:
                        os.link(self.tmp, p.path)  # fails if the target appeared meanwhile
                        os.unlink(self.tmp)
                    except FileExistsError:
                        raise OutputError(f"{p.named}: appeared while writing; not overwritten") from None
                    except OSError:  # a file system without hard links
                        os.rename(self.tmp, p.path)
            except OSError as exc:
                raise OutputError(f"{p.named}: cannot write: {_fault(exc)}") from None
            self.done = True
            if p.manifest:
                _write_sidecar(p, self.digest)

    def discard(self) -> None:
        if not self.done:
            with suppress(OSError):
                self.tmp.unlink()
            _remove_empty(self.parents)
            self.done = True


def write_text(path: str | os.PathLike[str], text: str, *, owner: Owner | None = None,
               command: str = "mr-strut", replace: bool = False) -> Path:
    """Write a text file as an output: complete, with the user's umask, never over what the plan
    for ``path`` protects.  With a deferred plan the file is renamed into place by
    :func:`commit_pending`.  ``replace``: when no plan is registered for ``path`` (a library
    caller, not a command), an existing file is replaced.  Returns the path."""
    p = _plan_for(path, "file", owner, command, replace)
    check(p)
    parents = _mkparents(p)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{p.path.name}.tmp-", dir=p.path.parent)
    except OSError as exc:
        _remove_empty(parents)
        raise OutputError(f"{p.named}: cannot write in {p.path.parent}: {_fault(exc)}") from None
    staged = _StagedFile(p, Path(tmp_name), parents=parents, digest=hashlib.sha256(text.encode("utf-8")).hexdigest())
    with _lock:
        _pending.append(staged)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            os.fchmod(fh.fileno(), file_mode())
            fh.write(text)
        if not p.deferred:
            staged.commit()
    except OSError as exc:
        staged.discard()
        raise OutputError(f"{p.named}: cannot write: {_fault(exc)}") from None
    except BaseException:
        staged.discard()
        raise
    finally:
        if staged.done:
            with _lock, suppress(ValueError):
                _pending.remove(staged)
    return p.path


# -- directories --------------------------------------------------------------------------------
class StagedDirectory:
    """A new directory built at :attr:`path` (inside a hidden temporary beside the target) and
    moved onto the target by :meth:`commit`.  Until then, :func:`discard_pending` (which the
    command line runs on any failure or interrupt) and interpreter exit remove it."""

    def __init__(self, plan_: Plan, marker: str | None, create: bool) -> None:
        self.plan = plan_
        self.marker = marker
        self.parents = _mkparents(plan_)
        try:
            self.holder = Path(tempfile.mkdtemp(prefix=f".{plan_.path.name}.tmp-", dir=plan_.path.parent))
            os.chmod(self.holder, dir_mode())
            self.path = self.holder / plan_.path.name
            if create:
                self.path.mkdir(mode=dir_mode())
                os.chmod(self.path, dir_mode())
        except OSError as exc:
            _remove_empty(self.parents)
            raise OutputError(f"{plan_.named}: cannot create: {_fault(exc)}") from None
        self.done = False
        with _lock:
            _pending.append(self)

    def commit(self) -> Path:
        """Move the complete directory into place (with --force over its own earlier output)."""
        p = self.plan
        if self.done:
            return p.path
        try:
            if not self.path.is_dir():
                raise OutputError(f"{p.named}: nothing was written")
            if self.marker is not None:
                write_marker(self.path, self.marker)
            with hold_signals():
                check(p)
                old = self.holder / ".replaced"
                replaced = False
                if p.path.is_dir():
                    if any(p.path.iterdir()):
                        os.rename(p.path, old)  # its own earlier output (checked above)
                        replaced = True
                    else:
                        p.path.rmdir()
                try:
                    os.rename(self.path, p.path)
                except OSError:
                    if replaced:
                        os.rename(old, p.path)
                    raise
                self.done = True
        except OSError as exc:
            self.discard()
            raise OutputError(f"{p.named}: cannot write: {_fault(exc)}") from None
        except BaseException:
            self.discard()
            raise
        shutil.rmtree(self.holder, ignore_errors=True)
        with _lock, suppress(ValueError):
            _pending.remove(self)
        return p.path

    def discard(self) -> None:
        shutil.rmtree(self.holder, ignore_errors=True)
        if not self.done:
            _remove_empty(self.parents)
        self.done = True
        with _lock, suppress(ValueError):
            _pending.remove(self)


def stage_directory(path: str | os.PathLike[str], *, marker: str | None = None, owner: Owner | None = None,
                    create: bool = True, command: str = "mr-strut") -> StagedDirectory:
    """Begin a new output directory for ``path`` (checked against its plan, or the default one).
    ``marker``: the command's name, written with the list of its files into the directory so that
    ``--force`` can recognise it (and the owner defaults to that marker).  ``create=False`` leaves
    :attr:`StagedDirectory.path` to be created by the writer (a bag writer makes its own)."""
    if owner is None and marker is not None:
        owner = owned_by_marker(marker)
    p = _plan_for(path, "dir", owner, command)
    check(p)
    return StagedDirectory(p, marker, create)


# -- what the command line does at the end --------------------------------------------------------
def commit_pending() -> None:
    """Rename the complete deferred files into place (the command succeeded)."""
    with _lock:
        items = list(_pending)
    for item in items:
        if isinstance(item, _StagedFile) and not item.done:
            item.commit()
            with _lock, suppress(ValueError):
                _pending.remove(item)


def discard_pending() -> None:
    """Remove every temporary not yet renamed into place (the command failed or was interrupted)."""
    with _lock:
        items = list(_pending)
        _pending.clear()
    for item in items:
        with suppress(Exception):
            item.discard()


def _discard_at_exit() -> None:
    discard_pending()


atexit.register(_discard_at_exit)
