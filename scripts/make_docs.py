"""Regenerate the README's results section and the small figures under docs/ from a report.

Usage: python scripts/make_docs.py [REPORT_DIR]   (default results/report)

Copies the case overlays as small PNGs to docs/ and replaces the text between the markers
``<!-- results:start -->`` and ``<!-- results:end -->`` in README.md with the summary and
claims tables of the report (as produced, numbers untouched).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- results:start -->", "<!-- results:end -->"


def main(report_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    docs = ROOT / "docs"
    docs.mkdir(exist_ok=True)
    figs = []
    for stem in (
        "overlay_case1",
        "overlay_case2",
        "gp_vs_nn",
        "online_error",
        "overlay_harmonic_drive_case1",
        "overlay_harmonic_drive_case3",
        "sweep_stiffness_settling_time",
        "sweep_hd_data_size_final_error",
        "backoff_per_retrain",
        "tracking_circle_fast",
        "tracking_chirp",
        "tracking_harmonic_drive_hd_prior_circle_fast",
    ):
        src = report_dir / f"{stem}.png"
        if not src.exists():
            continue
        img = mpimg.imread(src)
        h, w = img.shape[:2]
        fig = plt.figure(figsize=(w / 150 * 0.6, h / 150 * 0.6), dpi=110)
        ax = fig.add_axes([0, 0, 1, 1])
        ax.imshow(img)
        ax.axis("off")
        fig.savefig(docs / f"{stem}.png", dpi=110)
        plt.close(fig)
        figs.append(stem)
    summary = (report_dir / "summary.md").read_text()
    claims = (report_dir / "claims.md").read_text()
    lc = report_dir / "learning_curve.md"
    designs = report_dir / "designs.md"
    parts = [
        START,
        "",
        "Produced by `make reproduce-all` and `make docs`, numbers as measured. "
        "Solve times in the summary come from two runs in parallel on 2 cores, sometimes "
        "beside a compiler building a GP model; `make bench` times one run at a time.",
        "",
        "### Claims of the report",
        "",
        claims,
    ]
    if designs.exists():
        parts += [
            "### Settling to 1e-3 rad: the report's design, the near-limit design and the "
            "physical limit",
            "",
            designs.read_text(),
        ]
    unc = report_dir / "uncertainty.md"
    if unc.exists():
        parts += [
            "### Uncertainty-aware GP-MPC: a link limit on the harmonic-drive arm",
            "",
            unc.read_text(),
        ]
    trk = report_dir / "tracking.md"
    if trk.exists():
        parts += [
            "### Tracking: references x controllers x sensors (issue 15)",
            "",
            trk.read_text(),
        ]
    parts += ["### Summary (one row per run)", "", summary]
    if lc.exists():
        parts += ["### GP vs NN prediction RMSE by training-set size", "", lc.read_text()]
    ds = report_dir / "datasets.md"
    if ds.exists():
        parts += ["### What each dataset covers (training points)", "", ds.read_text()]
    parts += [f"![{s}](docs/{s}.png)" for s in figs]
    parts += ["", END]
    readme = ROOT / "README.md"
    text = readme.read_text()
    if START in text and END in text:
        pre, rest = text.split(START, 1)
        _, post = rest.split(END, 1)
        text = pre + "\n".join(parts) + post
    else:
        text = text.rstrip() + "\n\n## Results\n\n" + "\n".join(parts) + "\n"
    readme.write_text(text)
    print(f"updated README.md and docs/ ({', '.join(figs)})")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "results" / "report")
