"""The `slidejax` command: reproduce the paper, plan, simulate, and plan batches from files."""

from ._cli._main import configure_cache, main

__all__ = ["configure_cache", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
