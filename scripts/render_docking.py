"""Render docs/img/docking.png: the belt hands the box to the docked robot's powered tray.

    MUJOCO_GL=osmesa .venv/bin/python scripts/render_docking.py docs/img/docking.png

Four frames from the `dock` camera of one simulation (real physics, the robot's own
locomotion firmware holding the docking posture).
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from PIL import Image, ImageDraw  # noqa: E402

from services.physics.sim import Simulation  # noqa: E402

W, H, LABEL = 640, 420, 28  # one frame (cropped from a 1600 x 1000 render) and its caption strip


def main(out: str) -> None:
    s = Simulation(controller="locomotion")
    frames: list[tuple[str, Image.Image]] = []

    def grab(label: str) -> None:
        png = s.snapshot(camera="dock", width=1600, height=1000)
        frames.append((label, Image.open(io.BytesIO(png)).convert("RGB").crop((540, 300, 540 + W, 300 + H))))

    try:
        s.place_robot("dock", mode="lie")
        s.body.set_command(mode="lie", tray=0.3)
        s.run(2.5)
        s.conveyor.spawn_box()
        s.conveyor.set_speed(0.3)
        s.run(30, until=lambda: s.conveyor.state()["box_x"] > 0.25)
        grab("the belt carries the box to its end")
        s.run(10, until=lambda: s.conveyor.state()["box_x"] > 0.50)
        grab("off the belt, onto the powered tray")
        s.run(10, until=lambda: s.body.tray_speed == 0.0 and s.body.box_on_tray())
        s.run(1.0)
        grab("seated against the far rim; rollers stopped")
        s.conveyor.set_speed(0.0)
        s.body.set_command(mode="stand")
        s.run(2.5)
        grab("standing up with the box")
    finally:
        s.close()
    sheet = Image.new("RGB", (2 * W, 2 * (H + LABEL)), "white")
    draw = ImageDraw.Draw(sheet)
    for i, (label, im) in enumerate(frames):
        x, y = (i % 2) * W, (i // 2) * (H + LABEL)
        sheet.paste(im, (x, y + LABEL))
        draw.text((x + 10, y + 8), f"{i + 1}. {label}", fill="black")
    sheet.save(out)
    print(f"wrote {out} ({s.time:.1f} s simulated)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/img/docking.png")
