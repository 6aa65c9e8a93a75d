"""The command line and its files: commands, body and goal readers, the resumable writer, shards.

Only the cheap names are re-exported here, so that `slidejax --help` imports no JAX model code;
the readers (`load_body`, `read_goals`) are re-exported by the package face from `_cli._io`.
"""

from ._main import main
from ._writer import ResultWriter

__all__ = ["ResultWriter", "main"]
