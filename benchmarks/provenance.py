"""What every results file states: the commit it was made at and the machine's load."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def commit() -> str:
    """The commit the results are made at, "+dirty" when tracked files differ from it."""

    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "-uno") else "")


def uptime() -> str:
    """`uptime`'s line: the load averages beside the figures (the machine is shared)."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def write_results(folder: Path, stem: str, info: dict, report: Callable[[dict], str]) -> None:
    """`info` as `stem.json` and its `report(info)` as `stem.md` in `folder`; prints the report."""
    folder.mkdir(exist_ok=True)
    (folder / f"{stem}.json").write_text(json.dumps(info, indent=1))
    text = report(info)
    (folder / f"{stem}.md").write_text(text)
    print(text)
