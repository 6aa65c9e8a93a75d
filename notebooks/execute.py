"""Execute notebooks in place, so that they are committed with their outputs.

    python notebooks/execute.py                      # every notebook in this folder
    python notebooks/execute.py notebooks/02_*.ipynb # some of them

Each notebook runs in its own folder (as the test suite's nbmake runs it) on the
`python3` kernel; run it with the environment that has slidejax installed (e.g.
`.venv/bin/python notebooks/execute.py`). A failing cell stops that notebook, leaves its
file untouched and makes the exit code 1.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import nbclient
import nbformat


def execute(path: Path, timeout: int = 1800) -> float:
    """Run every cell of notebook `path` and write it back with outputs; returns seconds."""
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    client = nbclient.NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    nbformat.write(nb, path)
    return time.perf_counter() - t0


def main(argv) -> int:
    paths = [Path(a) for a in argv] or sorted(Path(__file__).parent.glob("*.ipynb"))
    failed = []
    for path in paths:
        try:
            print(f"{path}: executed in {execute(path):.0f} s", flush=True)
        except (nbclient.exceptions.CellExecutionError, nbclient.exceptions.DeadKernelError) as e:
            print(f"{path}: FAILED, left as it was\n{str(e)[-2000:]}", file=sys.stderr, flush=True)
            failed.append(path)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
