"""User-facing errors: one clear message, exit code 2 at the command line."""

from __future__ import annotations

from pathlib import Path

__all__ = ["InputError", "Interrupted", "format_validation_error", "yaml_line", "yaml_error", "read_text"]


class InputError(ValueError):
    """Bad input from the user: a file, a field, a value.  Its message is shown as is."""


class Interrupted(InputError):
    """The user interrupted a long run (Ctrl-C, or SIGTERM); the message says what was kept."""


#: The signal that interrupted this process ("SIGINT" or "SIGTERM"), set by the command line's handler.
received_signal = "SIGINT"


def yaml_error(path, exc) -> InputError:
    """One line for a PyYAML error: file, line, what the parser expected."""
    mark = getattr(exc, "problem_mark", None)
    where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
    what = " ".join(str(getattr(exc, "problem", None) or exc).split())
    return InputError(f"{where}: not valid YAML: {what}")


def read_text(path) -> str:
    """A file's text, or an :class:`InputError` that names the file and what is wrong."""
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


def format_validation_error(exc, source: str, node=None) -> str:
    """One message naming every rejected field (dotted path, YAML line, reason)."""
    parts = []
    for err in exc.errors():
        # Drop the discriminator tags and validator names pydantic adds to the location.
        loc = [p for p in err["loc"] if not (isinstance(p, str) and (
            p in _TAGS or p.startswith(("function-", "tagged-union"))))]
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
        parts.append(f"{where}: {dotted}: {msg}")
    return "\n".join(parts)
