"""The append-only evaluation journal: one JSON line per evaluation, replayed by ``--resume``.

Integrity: ``journal/study.json`` names the study the journal belongs to (a
fingerprint of everything that changes the numbers: the study's settings, its
cases, the plant profile and the toolkit version, with one hash per part so that
a refusal can say what changed), and every record carries a checksum of its own
content.  A resume refuses a journal of another study; a record whose checksum,
JSON or keys are wrong is skipped (and evaluated again), never trusted.  A lock
file keeps two runs out of one results folder.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..errors import InputError
from ..files import replaced_whole
from ..tuning.optimize import Tracker

__all__ = ["Journal", "read_journal", "order_journal", "checksum", "write_identity", "check_identity", "Lock", "RECORD_KEYS"]

#: Keys every journal record has (what a replay reads).
RECORD_KEYS = ("eval", "y_asked", "y", "x", "value", "penalized", "feasible", "reason")
IDENTITY = "study.json"


def checksum(rec: dict) -> str:
    """SHA-256 (first 16 hex digits) of a record without its ``crc``, keys sorted."""
    body = {k: v for k, v in rec.items() if k != "crc"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]


def scan_journal(path: Path) -> tuple[dict, list]:
    """``(cache, bad)``: ``Tracker.key(y_asked) -> record`` of the sound records, and the 1-based line
    numbers of the records skipped (bad JSON, missing keys, wrong checksum).  A last line cut by a kill is
    not counted as bad."""
    cache, bad = {}, []
    if not path.exists():
        return cache, bad
    lines = path.read_bytes().split(b"\n")
    cut = lines[-1] != b""  # no newline at the end: the last line was being written
    for i, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
            ok = (isinstance(rec, dict) and all(k in rec for k in RECORD_KEYS)
                  and rec.get("crc") == checksum(rec) and isinstance(rec["y_asked"], list))
        except (json.JSONDecodeError, UnicodeDecodeError, TypeError):
            ok = False
        if not ok:
            if not (cut and i == len(lines)):
                bad.append(i)
            continue
        rec["y_eval"] = rec["y"]
        cache[Tracker.key(rec["y_asked"])] = rec
    return cache, bad


def read_journal(path: Path) -> dict:
    """``Tracker.key(y) -> record`` of a journal's sound records."""
    return scan_journal(path)[0]


def repair_journal(path: Path) -> list:
    """Rewrite a journal with its sound records only (atomically); returns the skipped line numbers."""
    if not path.exists():
        return []
    _, bad = scan_journal(path)
    raw = path.read_bytes()
    if not bad and raw.endswith(b"\n") or not raw:
        return bad
    lines = raw.split(b"\n")
    drop = set(bad) | ({len(lines)} if lines[-1] else set())  # the bad ones, and a last line cut by a kill
    keep = [l for i, l in enumerate(lines, start=1) if l.strip() and i not in drop]
    with replaced_whole(path) as tmp:
        tmp.write_bytes(b"".join(l + b"\n" for l in keep))
    return bad


def order_journal(path: Path) -> bool:
    """Put a journal's records in the order of their evaluation numbers (atomically; True if it moved any).

    A resumed run appends the evaluations it made again (a record skipped as corrupt, a line cut by a kill)
    at the end of the file; ordered, each takes its original place, so that a repaired journal is the
    uninterrupted run's, record for record."""
    if not path.exists():
        return False
    lines = [l for l in path.read_bytes().split(b"\n") if l.strip()]
    evals = []
    for l in lines:
        try:
            evals.append(int(json.loads(l)["eval"]))
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError):
            return False  # (not a journal this run wrote whole: left as it is)
    order = sorted(range(len(lines)), key=lambda i: evals[i])
    if order == list(range(len(lines))):
        return False
    with replaced_whole(path) as tmp:
        tmp.write_bytes(b"".join(lines[i] + b"\n" for i in order))
    return True


class Journal:
    """Append-only JSON lines with a checksum each, flushed to disk per evaluation."""

    def __init__(self, path: Path, resume: bool):
        """``resume``: append (the runner has repaired the file first, :func:`repair_journal`)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = path.open("a" if resume else "w")

    def __call__(self, rec: dict) -> None:
        rec = dict(rec)
        rec["crc"] = checksum(rec)
        self.fh.write(json.dumps(rec) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        """Close the journal's file (every record already written and flushed)."""
        self.fh.close()


# ---------------------------------------------------------------------------
# Which study a journal belongs to
# ---------------------------------------------------------------------------

def _flat(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    elif isinstance(d, list) and len(d) <= 20 and all(not isinstance(v, (dict, list)) for v in d):
        out[prefix[:-1]] = d
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.update(_flat(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


def identity(parts: dict) -> dict:
    """``{"fingerprint", "parts": {name: hash}, "values": flat settings}`` of a study's parts."""
    hashes = {k: hashlib.sha256(json.dumps(v, sort_keys=True, default=str).encode()).hexdigest()[:16]
              for k, v in parts.items()}
    fp = hashlib.sha256(json.dumps(hashes, sort_keys=True).encode()).hexdigest()[:20]
    values = {k: v for k, v in _flat({k: parts[k] for k in parts if k != "cases"}).items()}
    return {"fingerprint": fp, "parts": hashes, "values": values}


def write_identity(journal_dir: Path, ident: dict) -> None:
    """Write the study's fingerprint into its journal folder, whole (see :func:`check_identity`)."""
    journal_dir.mkdir(parents=True, exist_ok=True)
    with replaced_whole(journal_dir / IDENTITY) as tmp:
        tmp.write_text(json.dumps(ident, indent=1, default=str))


def check_identity(journal_dir: Path, ident: dict) -> None:
    """Refuse (InputError) to resume a journal written by another study, saying what changed."""
    p = journal_dir / IDENTITY
    has_records = any(journal_dir.glob("*.jsonl"))
    if not p.exists():
        if has_records:
            raise InputError(f"{journal_dir}: the journal does not say which study wrote it (an older version of "
                             f"smc-tune, or a damaged folder): run without --resume to start again")
        return
    try:
        old = json.loads(p.read_text())
        old_fp, old_parts, old_vals = old["fingerprint"], old["parts"], old.get("values", {})
    except (json.JSONDecodeError, KeyError, TypeError):
        raise InputError(f"{p}: damaged; run without --resume to start again") from None
    if old_fp == ident["fingerprint"]:
        return
    changed = [k for k in sorted(set(old_parts) | set(ident["parts"])) if old_parts.get(k) != ident["parts"].get(k)]
    diffs = []
    new_vals = ident["values"]
    for k in sorted(set(old_vals) | set(new_vals)):
        if old_vals.get(k) != new_vals.get(k):
            diffs.append(f"{k}: {_show(old_vals.get(k))} -> {_show(new_vals.get(k))}")
    what = "; ".join(diffs[:4]) + (f"; and {len(diffs) - 4} more" if len(diffs) > 4 else "")
    if not what:
        what = ("its " + ", ".join(changed) + " changed") if changed else \
            "its fingerprint changed, though no part it records did (a journal of another toolkit version)"
    raise InputError(f"cannot resume: the journal in {journal_dir} was written by another version of this study "
                     f"({what}); run without --resume to start again")


def _show(v) -> str:
    s = "(none)" if v is None else json.dumps(v, default=str)
    return s if len(s) <= 40 else s[:37] + "..."


class Lock:
    """An exclusive lock on a results folder (``.lock``, released when the process ends, however it ends)."""

    def __init__(self, folder: Path):
        import fcntl

        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / ".lock"
        self.fh = self.path.open("a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.seek(0)
            who = self.fh.read().strip() or "another process"
            self.fh.close()
            raise InputError(f"{folder} is in use by another smc-tune run ({who}); wait for it to end or "
                             f"choose another --out") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"pid {os.getpid()}")
        self.fh.flush()

    def release(self):
        """Let the next run into the folder."""
        import fcntl

        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
        finally:
            self.fh.close()
