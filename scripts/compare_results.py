"""Did a change move any number? Compare two results folders run file by run file.

usage: .venv/bin/python scripts/compare_results.py BEFORE_DIR AFTER_DIR [--tol 1e-9]

Every numeric dataset of every ``*.h5`` pair (matched by relative path) and every numeric
``/metrics`` attribute, the figures measured on a clock left out by name
(:data:`flexjoint.io.compare.WALL_CLOCK`). Prints one line per file that differs beyond
``--tol`` (its largest difference and where) or is on one side only, then a summary; exits 1
if anything differs. The workplace's ``compare-results`` looks at fewer groups and misses
some of the package's clock fields (:mod:`flexjoint.io.compare`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexjoint.io.compare import compare_folders


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--tol", type=float, default=1e-9, help="largest |difference| allowed")
    a = ap.parse_args(argv)
    for d in (a.before, a.after):
        if not d.is_dir():
            print(f"compare_results: {d}: not a folder", file=sys.stderr)
            return 2
    cmp = compare_folders(a.before, a.after, a.tol)
    for line in cmp.lines:
        print(line)
    print(
        f"{cmp.compared} run files compared, {len(cmp.lines)} differ beyond {a.tol:g} "
        "(the clock's figures left out)"
    )
    return 0 if cmp.same else 1


if __name__ == "__main__":
    sys.exit(main())
