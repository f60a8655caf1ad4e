"""Where nodes may read and write files, and how they write them (anyone on the DDS domain can
set a node's path parameters, so these rules hold whatever a parameter says).

- Confinement: every file-path parameter resolves inside the node's data root (`data_root`,
  default the node's working directory at start): a relative path is relative to it, and after
  `..` and symlinks the path must stay inside. A path outside gets one refusal text that does
  not depend on whether it exists: a lexically outside path is refused without touching the
  file system, so the answer reveals nothing about it.
- No overwriting of a file orthocal did not write: a YAML document may replace an existing file
  only if that file carries the same orthocal marker (`schema: orthocal.calibration/1`,
  `orthocal_noise_model:`, ...); anything else (another file, a folder) is refused, naming it.
- Atomic writes: a document goes to a hidden temporary file beside the target, is flushed and
  fsynced, then renamed over it, so a full disk leaves the old file or none, never half a file.
- Command-line paths (input_file, output_file, output_folder): checked before a command does
  its work, so a missing input or an output that cannot be written is one line naming the
  option, the path and the problem, not a traceback after minutes of work.
"""
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import yaml

from .errors import InvalidInputError, OrthocalError

MARKER_BYTES = 4096                  # how much of a file is read to find its orthocal marker
NOISE_MODEL_MARKER = "orthocal_noise_model"
_SCHEMA_LINE = re.compile(r"schema:\s*['\"]?(orthocal\.[a-z_]+/\d+)['\"]?\s*$")
_NOISE_LINE = re.compile(rf"{NOISE_MODEL_MARKER}:\s*$")


class FileRefusedError(OrthocalError, PermissionError):
    """A write orthocal refuses (a file it did not write, a folder, outside the data root)."""


class PathArgumentError(OrthocalError, ValueError):
    """A command-line path that cannot serve: missing, the wrong kind, or not writable."""


@dataclass(frozen=True)
class DataRoot:
    """A node's data root: `real` (absolute, symlinks resolved) and `given` (absolute, as
    named: an absolute path spelt through a symlinked root is inside it too)."""
    real: Path
    given: Path

    def __fspath__(self):
        return str(self.real)

    def __str__(self):
        return str(self.real)


def data_root(value, cwd=None):
    """The DataRoot of a node: `value`, or the working directory (`cwd`, default os.getcwd())
    when empty. Raises InvalidInputError unless it is an existing folder."""
    base = Path(cwd or os.getcwd())
    given = Path(value) if value else base
    given = Path(os.path.normpath(given if given.is_absolute() else base / given))
    real = given.resolve()
    if not real.is_dir():
        raise InvalidInputError(f"data_root must be an existing folder, not {str(value)!r}")
    return DataRoot(real, given)


def outside_refusal(name):
    """The one answer for a path outside the data root (it names the parameter, not the path)."""
    return f"{name} must be inside the data root (data_root)"


def _within(path, root):
    return path == root or root in path.parents


def inside(root, name, value):
    """(resolved absolute Path, None) for a path parameter inside the DataRoot `root`, else
    (None, outside_refusal(name)). Lexically outside: refused before any file-system access;
    lexically inside: resolved (symlinks) and checked again."""
    if not isinstance(root, DataRoot):
        root = DataRoot(Path(root), Path(root))
    if not isinstance(value, str) or not value or "\x00" in value:
        return None, outside_refusal(name)
    p = Path(value)
    joined = p if p.is_absolute() else root.real / p
    lexical = Path(os.path.normpath(joined))
    if not (_within(lexical, root.real) or _within(lexical, root.given)):
        return None, outside_refusal(name)
    try:
        real = joined.resolve()
    except (OSError, RuntimeError):           # a symlink loop: not a usable path either way
        return None, outside_refusal(name)
    if not _within(real, root.real):
        return None, outside_refusal(name)
    return real, None


def marker(path):
    """The orthocal marker of an existing regular file (its `schema: orthocal.x/n` value, or
    NOISE_MODEL_MARKER), None for any other file. Reads at most MARKER_BYTES."""
    try:
        with open(path, "rb") as f:
            head = f.read(MARKER_BYTES)
    except OSError:
        return None
    for line in head.decode("utf8", "replace").splitlines():
        s = line.strip()
        if not s or s.startswith("#") or s == "---":
            continue
        m = _SCHEMA_LINE.fullmatch(s)
        if m:
            return m.group(1)
        return NOISE_MODEL_MARKER if _NOISE_LINE.fullmatch(s) else None
    return None


def overwrite_refusal(path, kind):
    """None if `path` may be written with a document of marker `kind` (it does not exist, or it
    is an orthocal file of the same kind), else why not (naming the file)."""
    path = Path(path)
    if not os.path.lexists(path):
        return None
    if path.is_file() and marker(path) == kind:
        return None
    what = "a folder" if path.is_dir() else "not an orthocal file of this kind"
    return (f"{path} exists and is {what} ({kind} expected); orthocal does not overwrite "
            "files it did not write: choose another path or move that file")


def write_atomic(path, text, kind):
    """Write `text` to `path` atomically (temporary file beside it, fsync, rename), refusing to
    replace a file that is not an orthocal file of marker `kind` (FileRefusedError). Raises
    OSError when the write fails (the temporary file is removed, the old file stays)."""
    path = Path(path)
    why = overwrite_refusal(path, kind)
    if why:
        raise FileRefusedError(why)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "x", encoding="utf8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        why = overwrite_refusal(path, kind)          # appeared meanwhile
        if why:
            raise FileRefusedError(why)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return path


# ------------------------------------------------------------------ command-line paths
ROS_ARG_FILES = ("--params-file", "--log-config-file")      # rcl's options that name a file


def _in_the_way(path):
    """The file that stands where a folder on the way to `path` should be, said; else None."""
    for up in Path(path).parents:
        if up.is_dir():
            return None
        if os.path.lexists(up):
            return f"{up} is a file, not a folder"
    return None


def _reason(err):
    return err.strerror or str(err)


def input_file(path, what, missing_ok=False):
    """Path of an existing, readable regular file; PathArgumentError naming `what` (the option)
    otherwise. missing_ok: a missing path is returned for the caller to explain."""
    p = Path(path)
    if p.is_dir():
        raise PathArgumentError(f"{what} {p} is a folder, not a file")
    if not p.exists():
        if missing_ok:
            return p
        raise PathArgumentError(f"{what} {p}: {_in_the_way(p) or 'does not exist'}")
    if not os.access(p, os.R_OK):
        raise PathArgumentError(f"{what} {p} cannot be read (permission denied)")
    return p


def _writable_in(folder, what, path):
    """PathArgumentError unless a new file can be made in `folder` (tried, then removed: the
    permission bits do not tell for root, nor for a read-only mount)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".orthocal-probe-", dir=folder)
    except OSError as err:
        raise PathArgumentError(f"{what} {path}: cannot write in {folder}: {_reason(err)}"
                                ) from None
    os.close(fd)
    os.unlink(probe)


def write_refusal(path, what, folder=True):
    """Why nothing can be written at `path` (a folder with `folder`, else a file), naming `what`
    and the folder, or None: the nearest existing folder on the way must take a new file (a
    missing folder is made there later). For a node's path parameters at start and at set."""
    p = Path(path)
    if not folder and p.is_dir():
        return f"{what} {p} is a folder, not a file"
    up = p if folder and p.is_dir() else p.parent
    while not up.is_dir():
        if os.path.lexists(up):
            return f"{what} {p}: {up} is a file, not a folder"
        up = up.parent
    try:
        _writable_in(up, what, p)
    except PathArgumentError as err:
        return str(err)
    return None


def output_file(path, what, kind=None):
    """Path of a file a command may write: not a folder, in an existing folder that takes a new
    file, and (with an orthocal marker `kind`) not a file write_atomic would refuse."""
    p = Path(path)
    if p.is_dir():
        raise PathArgumentError(f"{what} {p} is a folder, not a file")
    parent = p.parent
    if not parent.is_dir():
        why = _in_the_way(p) or f"folder {parent} does not exist"
        raise PathArgumentError(f"{what} {p}: {why}")
    why = overwrite_refusal(p, kind) if kind else None
    if why:
        raise PathArgumentError(f"{what} {why}")
    _writable_in(parent, what, p)
    if kind is None and p.exists() and not os.access(p, os.W_OK):
        raise PathArgumentError(f"{what} {p} cannot be written (permission denied)")
    return p


def output_folder(path, what):
    """An output folder, created (with its parents) if missing, that takes new files."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_dir():
        raise PathArgumentError(f"{what} {p} is a file, not a folder")
    if not p.is_dir():
        if _in_the_way(p):
            raise PathArgumentError(f"{what} {p}: {_in_the_way(p)}")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise PathArgumentError(f"{what} {p} cannot be created: {_reason(err)}") from None
    _writable_in(p, what, p)
    return p


def ros_arg_files(argv):
    """Check the files rcl's arguments name (`--ros-args --params-file F`): rcl's own error
    for a missing one is a traceback from rclpy.init."""
    if "--ros-args" not in argv:
        return
    args = argv[argv.index("--ros-args"):]
    for opt, value in zip(args, args[1:]):
        if opt in ROS_ARG_FILES:
            input_file(value, opt)
            if opt == "--params-file":
                params_yaml(value, opt)


def _params_tree(doc):
    """Whether `doc` is rcl's layout: namespaces / node names down to `ros__parameters: {}`."""
    return isinstance(doc, dict) and bool(doc) and all(
        isinstance(v, (dict, type(None))) if k == "ros__parameters" else _params_tree(v)
        for k, v in doc.items())


def _mixed_list(doc, at=""):
    """The first parameter whose list mixes types (rcl takes only uniform arrays), or None."""
    for k, v in (doc.items() if isinstance(doc, dict) else ()):
        name = f"{at}.{k}" if at and k != "ros__parameters" else ("" if k == "ros__parameters"
                                                               else k)
        if isinstance(v, list) and len({type(x) for x in v}) > 1:
            return name or k
        found = _mixed_list(v, name)
        if found:
            return found
    return None


def params_yaml(path, what="--params-file"):
    """A parameters file rcl can read (YAML, `NODE: {ros__parameters: {...}}`): rcl's parse
    error is a traceback from rclpy.init; a value of the wrong type is the node's to say."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        first = " ".join(str(getattr(err, "problem", None) or err).split())
        raise PathArgumentError(f"{what} {path}: not YAML ({first}{where})") from None
    except OSError as err:
        raise PathArgumentError(f"{what} {path} cannot be read: {_reason(err)}") from None
    if not _params_tree(doc):
        raise PathArgumentError(f"{what} {path}: not a ROS parameters file (expected "
                                "NODE_NAME: {ros__parameters: {NAME: VALUE}})")
    mixed = _mixed_list(doc)
    if mixed:
        raise PathArgumentError(f"{what} {path}: {mixed} mixes types in one list (a ROS "
                                "parameter array holds one type)")
