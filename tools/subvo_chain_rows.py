"""Where the SUBVO pool's marker chain lies in each frame of its first straight (issue #21).

The crawler drives towards the corner of a chain laid on the tiled floor; the chain's segment
across the view is the one non-repeating structure below the far wall, so its image row moves
only when the camera does, and moves farther the farther the camera went. This prints, per
frame, the row of that segment beside the logged interval and the ground truth's step, to
check the ground truth against the images without any SLAM.

The row is the centre of the darkest 9-row band of the mean over columns 40-300 (the chain is
darker than the tiles and their grout); it reads a few pixels below the chain's middle, the
same bias in every frame. Frames 10-48 only: later the chain leaves the band.

    ~/.cache/uwnav/train-venv-*/bin/python tools/subvo_chain_rows.py ../shared/datasets/subvo_pool_0_109
"""

import sys
from pathlib import Path

import cv2
import numpy as np

FIRST, LAST = 10, 48
ROWS = slice(15, 330)
COLUMNS = slice(40, 300)


def chain_row(path: Path) -> int:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise SystemExit(f"cannot read {path}")
    profile = image[ROWS, COLUMNS].astype(float).mean(axis=1).reshape(-1, 1)
    smooth = cv2.GaussianBlur(profile, (1, 9), 3).ravel()
    return int(np.argmin(smooth)) + ROWS.start


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/datasets/subvo_pool_0_109")
    times = np.loadtxt(root / "times.txt")
    positions = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)[:, :, 3]
    print("frame  interval_s  chain_row  row_step_px  truth_step_m")
    previous = None
    for frame in range(FIRST, LAST + 1):
        row = chain_row(root / "image_0" / f"{frame:06d}.png")
        interval = times[frame] - times[frame - 1]
        truth = np.linalg.norm(positions[frame] - positions[frame - 1])
        step = "" if previous is None else f"{row - previous:+d}"
        print(f"{frame:5d}  {interval:10.0f}  {row:9d}  {step:>11}  {truth:12.3f}")
        previous = row


if __name__ == "__main__":
    main()
