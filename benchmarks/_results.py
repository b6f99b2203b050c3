"""Shared by the benchmark scripts: merge one entry into a JSON results file, atomically; the options of a replay
on finished run folders, and the line that sums one up."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pilco_casadi._util.files import atomic_write_text


def merge_entry(path: Path, key: str, entry: Any) -> None:
    """Set ``key`` of the JSON object in ``path`` to ``entry`` and write the file atomically.

    The file is read just before writing (other benchmark processes may have merged their entries in
    the meantime) and replaced through a temporary file in the same folder (``atomic_write_text``), so a
    kill leaves either the old or the new file, never a truncated one.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(path.read_text()) if path.is_file() else {}
    data[key] = entry
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def replay_parser(doc: str, example_key: str) -> argparse.ArgumentParser:
    """The options every replay of finished run folders takes (``compete_limit.py``, ``spread_keep.py``): the
    folders, and ``--key`` naming them in the results file; the script adds the setting it replays."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders (with checkpoint.json)")
    p.add_argument("--key", required=True, help=f"names the runs replayed in the results file, such as {example_key}")
    return p


def changed_runs(rows: list[dict], setting: str) -> str:
    """The summary line of a replay: how many of its ``rows`` (one per run folder, ``changes_at`` None where the run
    is the same) the replayed ``setting`` (such as ``"solved_spread_cost = 0.5"``) changes, and which."""
    changed = [r["run"] for r in rows if r["changes_at"] is not None]
    return f"{len(changed)} of {len(rows)} runs change with {setting}" + (f": {', '.join(changed)}" if changed else "")
