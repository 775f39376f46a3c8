"""The `slide` command line: a thin layer that parses each command's options and calls the library.

`main` is the entry point; each command's parser and runner live in the module of its name."""

from comparisons.cli.main import main

__all__ = ["main"]
