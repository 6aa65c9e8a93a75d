"""Compiled executables kept on disk, and the rules for trusting the folder they live in."""
