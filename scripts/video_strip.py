"""Make README's frame strip (docs/img/video_shipped_cody.png) from what `cody video` writes.

Each row is one `cody video` episode of the shipped CoDy checkpoint, decoded back from the MP4
it wrote (so the picture shows the file a user gets, not a separate render), with frames at
the chosen agent steps and a row label on the left.

    MUJOCO_GL=egl python scripts/video_strip.py [--steps 0,60,125] [--seed 0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import imageio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from cody_tools.video import VideoConfig, make_video

ROOT = Path(__file__).resolve().parents[1]
ROWS = (("own", "CoDy agent\n(policy.pt)"), ("random", "random\nactions"))
LABEL_WIDTH = 120


def decoded_frames(policy: str, seed: int, size: int, folder: Path) -> list[np.ndarray]:
    """Run `cody video` on the shipped checkpoint and decode the MP4 it wrote."""
    out = folder / f"{policy}.mp4"
    make_video(VideoConfig(str(ROOT / "checkpoints" / "cartpole-balance-cody"), policy=policy, seed=seed,
                           size=size, out=str(out), show_progress=False))
    with imageio.get_reader(out) as reader:
        return [np.asarray(f) for f in reader]


def label_cell(text: str, height: int) -> np.ndarray:
    """A white cell with ``text`` centred, as wide as ``LABEL_WIDTH``."""
    image = Image.new("RGB", (LABEL_WIDTH, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=16)
    box = draw.multiline_textbbox((0, 0), text, font=font, align="center")
    xy = ((LABEL_WIDTH - (box[2] - box[0])) // 2, (height - (box[3] - box[1])) // 2)
    draw.multiline_text(xy, text, fill=(0, 0, 0), font=font, align="center")
    return np.asarray(image)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", default="0,60,125", help="agent steps to show, comma-separated")
    parser.add_argument("--seed", type=int, default=0, help="cody video --seed")
    parser.add_argument("--size", type=int, default=256, help="cody video --size")
    parser.add_argument("--out", default=str(ROOT / "docs" / "img" / "video_shipped_cody.png"))
    args = parser.parse_args()
    steps = [int(s) for s in args.steps.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for policy, text in ROWS:
            frames = decoded_frames(policy, args.seed, args.size, Path(tmp))
            rows.append(np.concatenate([label_cell(text, args.size)] + [frames[s] for s in steps], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out)
    print(f"strip: {args.out}")


if __name__ == "__main__":
    main()
