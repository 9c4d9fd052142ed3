"""Errors of the learning code that the CLI reports as one line (exit code 2).

:class:`FileFormatError` (alias :data:`LearningFileError`): a dataset or model file that is
missing, unreadable, of another kind or of another schema version; ``str`` is one line
``path: what was found; what was expected``. It is a ``ValueError``. Config problems raise
:class:`flexjoint.config.ConfigError`.
"""

from __future__ import annotations

from pathlib import Path


class FileFormatError(ValueError):
    """A dataset / model file that is missing, unreadable, of another kind or schema version.

    ``str`` is one line: ``path: what was found; what was expected``.
    """

    def __init__(self, path: str | Path, message: str):
        self.path, self.message = str(path), message
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}".replace("\n", " ")


LearningFileError = FileFormatError

__all__ = ["FileFormatError", "LearningFileError"]
