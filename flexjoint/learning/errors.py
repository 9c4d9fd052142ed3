"""Errors of the learning code that the CLI reports as one line (exit code 2).

:class:`FileFormatError` (alias :data:`LearningFileError`): a dataset or model file that is
missing, unreadable, of another kind or of another schema version; ``str`` is one line
``path: what was found; what was expected``. It is a ``ValueError``. Config problems raise
:class:`flexjoint.config.ConfigError`.
"""

from __future__ import annotations

from ..h5 import FileFormatError

LearningFileError = FileFormatError

__all__ = ["FileFormatError", "LearningFileError"]
