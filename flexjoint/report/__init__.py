"""The report: tables, claims with computed verdicts and figures, from result files only.

* :mod:`.data`: reading run, limits and model files; :mod:`.tables`: summary and designs;
  :mod:`.claims`: one function per claim of the report; :mod:`.figures`: matplotlib views;
  :mod:`.catalog`: scenario order, colours and labels; :mod:`.make`: ``flexjoint report``.
"""

from .make import make_report

__all__ = ["make_report"]
