"""The ``gcs`` command line: thin wrappers over the library, one module per command."""

from gcs.cli.app import main

__all__ = ["main"]
