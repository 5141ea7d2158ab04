"""``results.jsonl``: the append-only, crash-safe record of a batch run, and reading it back for ``--resume``.

Each completed scenario is one line, written with a single ``write`` and then flushed and fsynced, so a kill at
any moment loses at most the line being written.  Reading tolerates exactly that: an incomplete last line (no
trailing newline, or not valid JSON) is cut off the file, and its scenario runs again.  A damaged line in the
middle of the file is not something a kill produces; it raises :class:`ResultsFileError` rather than guess.

Next to it, ``batch-config.json`` records the planner options of the run; resuming with different options is
refused (the rows would not be comparable).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from primitives import FailsafeError

RESULTS_NAME = "results.jsonl"
CONFIG_NAME = "batch-config.json"


class ResultsFileError(FailsafeError):
    """``results.jsonl`` or ``batch-config.json`` cannot be used (damaged, or written with other options)."""


def read_rows(path: Path) -> tuple[list[dict[str, Any]], int]:
    """Rows of ``path`` and the byte length of its intact part (everything up to the last complete line)."""
    data = path.read_bytes()
    rows: list[dict[str, Any]] = []
    position = 0
    line_number = 0
    while position < len(data):
        end = data.find(b"\n", position)
        line_number += 1
        if end < 0:  # the last line was cut short by a kill: drop it
            break
        line = data[position:end].strip()
        if line:
            try:
                row = json.loads(line)
            except json.JSONDecodeError as error:
                if data[end + 1 :].strip():
                    raise ResultsFileError(
                        f"{path}:{line_number}: not a JSON row ({error.msg}); "
                        "the file is damaged in the middle, not just cut short"
                    ) from None
                break  # a garbled last line: treat like a cut-off one
            if not isinstance(row, dict) or not isinstance(row.get("id"), str):
                raise ResultsFileError(f"{path}:{line_number}: a row must be a JSON object with a string 'id'")
            rows.append(row)
        position = end + 1
    return rows, position


class ResultsStore:
    """Appends rows to ``DIR/results.jsonl``; ``open(resume=True)`` returns the rows already there."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / RESULTS_NAME
        self.config_path = self.out_dir / CONFIG_NAME
        self._file = None

    def open(self, *, resume: bool, config: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Create or reopen the results; return the completed rows by id (empty unless resuming).

        Raises :class:`ResultsFileError` if results exist and ``resume`` is false, or if the recorded
        planner options differ from ``config``.
        """
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise ResultsFileError(f"{self.out_dir} exists and is not a directory")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        done: dict[str, dict[str, Any]] = {}
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise ResultsFileError(f"{self.path} already exists; resume it or choose another output directory")
            self._check_config(config)
            rows, intact = read_rows(self.path)
            if intact < self.path.stat().st_size:
                with open(self.path, "r+b") as handle:  # cut the partial last line before appending
                    handle.truncate(intact)
                    handle.flush()
                    os.fsync(handle.fileno())
            for row in rows:
                done.setdefault(row["id"], row)  # a duplicate (never written by us) keeps its first row
        self.config_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        return done

    def _check_config(self, config: dict[str, Any]) -> None:
        if not self.config_path.exists():
            return
        try:
            recorded = json.loads(self.config_path.read_text())
        except json.JSONDecodeError:
            return  # a kill while writing the config: the rows are still usable
        old, new = recorded.get("plan_options"), config.get("plan_options")
        if old is not None and old != new:
            changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            details = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
            raise ResultsFileError(
                f"cannot resume {self.path} with different planner options ({details}); "
                "use the original options or another output directory"
            )

    def append(self, row: dict[str, Any]) -> None:
        """Write one row as one line, flushed and fsynced before returning."""
        self._file.write(json.dumps(row, allow_nan=False, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Close the file (again: nothing)."""
        if self._file is not None:
            self._file.close()
            self._file = None
