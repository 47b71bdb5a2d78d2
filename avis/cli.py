"""Entry point of the ``avis`` command: dispatches to avis.runtime.cli."""
from avis.runtime.cli import main

__all__ = ["main"]
