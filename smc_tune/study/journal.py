"""The append-only evaluation journal: one JSON line per evaluation, replayed by ``--resume``."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..optimize import Tracker

__all__ = ["Journal", "read_journal"]


def read_journal(path: Path) -> dict:
    """``Tracker.key(y) -> record`` of a journal (a line cut by a kill ends it)."""
    cache = {}
    if not path.exists():
        return cache
    with path.open() as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                break  # a line cut by a kill: everything before it counts
            rec["y_eval"] = rec["y"]
            cache[Tracker.key(rec["y_asked"])] = rec
    return cache


class Journal:
    """Append-only JSON lines, flushed to disk per evaluation."""

    def __init__(self, path: Path, resume: bool):
        path.parent.mkdir(parents=True, exist_ok=True)
        if resume and path.exists():
            # Drop a partial last line left by a kill.
            raw = path.read_bytes()
            if raw and not raw.endswith(b"\n"):
                path.write_bytes(raw[: raw.rfind(b"\n") + 1])
        self.fh = path.open("a" if resume else "w")

    def __call__(self, rec: dict) -> None:
        self.fh.write(json.dumps(rec) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        self.fh.close()
