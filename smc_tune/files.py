"""Input and output files: read a user's file safely, say on which line a value is wrong, replace a file whole.

Every reader here refuses what would hang or exhaust the process (a FIFO, a device, a file of over
:data:`MAX_FILE_BYTES`, a YAML document of billions of nodes) with an :class:`~smc_tune.errors.InputError` that
names the file; :func:`replaced_whole` writes a file so that a reader never sees half of it.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

from .errors import InputError

__all__ = ["read_text", "load_yaml", "yaml_line", "yaml_error", "format_validation_error", "shipped_or_path",
           "replaced_whole"]


def yaml_error(path, exc) -> InputError:
    """One line for a PyYAML error: file, line, what the parser expected."""
    mark = getattr(exc, "problem_mark", None)
    where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
    what = " ".join(str(getattr(exc, "problem", None) or exc).split())
    return InputError(f"{where}: not valid YAML: {what}")


#: Largest input file read [bytes]: a study, scenario, profile or gains file is a few kB.
MAX_FILE_BYTES = 1_000_000


def read_text(path) -> str:
    """A file's text, or an :class:`InputError` that names the file and what is wrong.

    Only regular files of at most :data:`MAX_FILE_BYTES` are read (a FIFO or a
    device would block or never end)."""
    import stat

    try:
        st = Path(path).stat()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: not a regular file (a pipe or a device): give a file")
    if st.st_size > MAX_FILE_BYTES:
        raise InputError(f"{path}: {st.st_size / 1e6:.1f} MB is more than an input file may hold "
                         f"(limit {MAX_FILE_BYTES / 1e6:.0f} MB)")
    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None


MAX_KEYS = 10_000  #: mapping keys in one input file at most


def _count_keys(node) -> int:
    """Mapping keys in a composed YAML tree (iteratively: a deep tree cannot exhaust the stack here)."""
    n, todo = 0, [node]
    while todo:
        nd = todo.pop()
        v = getattr(nd, "value", None)
        if isinstance(v, list):
            for item in v:
                if isinstance(item, tuple):
                    n += 1
                    todo.extend(item)
                else:
                    todo.append(item)
    return n


#: Deepest nesting of mappings and lists read (a study nests six deep).
MAX_DEPTH = 64


#: Parser events (scalars, mappings, lists) one input file may hold: a study has a few thousand.
MAX_EVENTS = 200_000


def _check_events(text: str, loader, path) -> None:
    """Refuse, from the parser's events alone (no tree is built, nothing recurses), a YAML file that nests deeper
    than :data:`MAX_DEPTH`, holds more than :data:`MAX_EVENTS` nodes, or uses an alias (``*name``): an alias
    repeats a subtree, and a kilobyte of nested aliases ("billion laughs", or ``a: &a [*a]``) expands without
    end.  (libyaml's composer recurses in C: a deep enough file would overflow its stack.)"""
    import yaml

    depth = n = 0
    for ev in yaml.parse(text, Loader=loader):
        n += 1
        if n > MAX_EVENTS:
            raise InputError(f"{path}: more than {MAX_EVENTS:,} values is more than an input file may hold")
        if isinstance(ev, yaml.AliasEvent):
            line = ev.start_mark.line + 1 if ev.start_mark is not None else "?"
            raise InputError(f"{path}:{line}: YAML aliases (*{ev.anchor}) are not read in input files: write the "
                             f"value out")
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                raise InputError(f"{path}: nested too deep to be a study, scenario or profile (a nesting limit "
                                 f"of {MAX_DEPTH})")
        elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


def shipped_or_path(name_or_path, folder, kind: str, shipped) -> Path:
    """The file of a shipped name (``folder/NAME.yaml``) or a path (anything ending in .yaml/.yml, with a slash,
    or an existing file); an unknown name is one :class:`InputError` listing ``shipped()``, the names there are."""
    s = str(name_or_path)
    if s.endswith((".yaml", ".yml")) or "/" in s or Path(s).is_file():
        return Path(s)
    path = Path(str(folder)) / f"{s}.yaml"
    if not path.is_file():
        raise InputError(f"unknown {kind} {s!r}; shipped {kind}s: {', '.join(shipped())}")
    return path


def load_yaml(path, text: str | None = None):
    """``(node, data)`` of a YAML file (the node tree gives lines for messages); one message on error."""
    import yaml

    text = read_text(path) if text is None else text
    # libyaml's parser where PyYAML was built with it (the same data and marks, several times faster).
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    deep = f"{path}: nested too deep to be a study, scenario or profile (a nesting limit of {MAX_DEPTH})"
    try:
        _check_events(text, loader, path)
        node = yaml.compose(text, Loader=loader)
        n_keys = _count_keys(node)
        if n_keys > MAX_KEYS:
            raise InputError(f"{path}: {n_keys:,} keys is more than an input file may hold (limit {MAX_KEYS:,})")
        return node, yaml.load(text, Loader=loader)
    except yaml.YAMLError as exc:
        raise yaml_error(path, exc) from None
    except RecursionError:
        raise InputError(deep) from None


def yaml_line(node, loc) -> int | None:
    """1-based line of the YAML node at path ``loc`` (keys and list indices), if found."""
    line = None
    for key in loc:
        if node is None:
            break
        if hasattr(node, "value") and isinstance(node.value, list) and node.value and isinstance(node.value[0], tuple):
            # A mapping: find the key.
            nxt = None
            for k, v in node.value:
                if getattr(k, "value", None) == str(key):
                    line = k.start_mark.line + 1
                    nxt = v
                    break
            node = nxt
        elif hasattr(node, "value") and isinstance(node.value, list) and isinstance(key, int):
            if 0 <= key < len(node.value):
                node = node.value[key]
                line = node.start_mark.line + 1
            else:
                node = None
        else:
            break
    return line


_TAGS = ("box", "circle", "point", "line", "figure_eight")
_TYPE_NAMES = ("int", "float", "str", "bool", "none", "list", "dict", "tuple", "FamilyPart", "ScenarioPart")


#: A message that starts with the dotted path of the field it is about (``reference.center[0] must be ...``).
_PATH_IN_MESSAGE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*) (?:must|should) ")


def format_validation_error(exc, source: str, node=None) -> str:
    """One message naming every rejected field (dotted path, YAML line, reason)."""
    parts = []
    for err in exc.errors()[:3]:  # (the first reasons: locating each one in the file costs a walk of it)
        # Drop the discriminator tags and validator names pydantic adds to the location.
        loc = [p for p in err["loc"] if not (isinstance(p, str) and (
            p in _TAGS or p.startswith(("function-", "tagged-union")) or "[" in p or p in _TYPE_NAMES))]
        msg0 = err["msg"][len("Value error, "):] if err["msg"].startswith("Value error, ") else err["msg"]
        m = _PATH_IN_MESSAGE.match(msg0) if not loc else None
        if m:  # a record's own check that names the field it refused (``start.y must be ...``): locate that
            loc = [int(q) if q.isdigit() else q for q in re.findall(r"[^.\[\]]+", m.group(1))]
        dotted = ".".join(str(p) for p in loc) or "(top level)"
        line = yaml_line(node, loc) if node is not None else None
        where = f"{source}:{line}" if line else source
        msg = err["msg"]
        if err["type"] == "extra_forbidden" or err["type"] == "unexpected_keyword_argument":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "required field is missing"
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        msg = re.sub(r"np\.float64\(([^)]*)\)", r"\1", msg)
        part = f"{where}: {msg}" if m else f"{where}: {dotted}: {msg}"
        if part not in parts:
            parts.append(part)
    # One line: the first reasons (a union of part kinds reports one per kind).
    more = exc.error_count() - 3
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


@contextlib.contextmanager
def replaced_whole(path, tmp=None):
    """``with replaced_whole(path) as tmp:`` write ``tmp``; on success it is renamed over ``path`` (a reader never
    sees half a file), on any failure (a full disk, a kill signal's exception) it is removed and the error goes on,
    naming ``path``: no ``.part`` file is left behind."""
    path = Path(path)
    tmp = Path(tmp) if tmp is not None else path.with_name(path.name + ".part")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(exc, OSError) and exc.filename in (None, str(tmp), tmp):
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise
