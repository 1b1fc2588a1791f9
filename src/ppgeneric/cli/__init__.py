"""The ``ppgeneric`` command: one module per command; nothing below imports this package."""

from .main import main

__all__ = ["main"]
