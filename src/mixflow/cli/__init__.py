"""The command line: ``mixflow run | routes | check | reproduce | calibrate`` (``mixflow.cli.main``)."""

from mixflow.cli.main import build_parser, main

__all__ = ["main", "build_parser"]
