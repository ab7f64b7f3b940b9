"""Compose docs/img/figure6.png from the four Figure 6 snapshots of one `overseer up` run.

    .venv/bin/python scripts/figure6.py out/run-YYYYMMDD-HHMMSS [docs/img/figure6.png]

`overseer up` saves fig6-1 ... fig6-4 (start, first goal reached, climbing the stairs,
second goal reached) in its run folder; this puts them on one 2 x 2 sheet.
"""

from __future__ import annotations

import sys
from pathlib import Path

from PIL import Image

STAGES = ("fig6-1-initial-position", "fig6-2-first-goal-reached", "fig6-3-climbing-the-stairs",
          "fig6-4-second-goal-reached")


def main(run: str, out: str = "docs/img/figure6.png", width: int = 640, height: int = 400) -> None:
    missing = [s for s in STAGES if not (Path(run) / f"{s}.png").is_file()]
    if missing:
        raise SystemExit(f"figure6: {run} lacks {', '.join(missing)} (did the run deliver?)")
    sheet = Image.new("RGB", (2 * width, 2 * height))
    for i, stage in enumerate(STAGES):
        im = Image.open(Path(run) / f"{stage}.png").convert("RGB").resize((width, height), Image.LANCZOS)
        sheet.paste(im, ((i % 2) * width, (i // 2) * height))
    sheet.save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(*sys.argv[1:3])
