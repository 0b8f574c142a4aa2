"""What the coffee task looks like from the front camera: the D0 start and a goal state.

    python benchmarks/coffee_scene.py [--size 256] [--seed 0]

Writes benchmarks/results/coffee_scene.png: left, a reset (pod in its start box, lid open);
middle, the pod in the holder with the lid still open (a near-miss); right, success (the pod in
the holder, the lid closed). States are set directly in the simulator, not rolled out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

import gcr.envs as E
from gcr.envs.coffee import LID_OPEN

OUT = Path(__file__).parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    env = E.make("coffee", cameras=("front",), image_size=args.size)
    obs, _ = env.reset(seed=args.seed)
    tiles = [obs["images"]["front"]]
    for lid in (LID_OPEN, 0.0):
        env.env.set_scene(env.env.seated_pod_pos(), lid)
        tiles.append(env.observe()["images"]["front"])
    assert env.sim_success(), "the last tile must show a success state"
    env.close()
    OUT.mkdir(exist_ok=True)
    gap = np.full((args.size, 4, 3), 255, np.uint8)
    imageio.imwrite(OUT / "coffee_scene.png", np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], axis=1))
    print(OUT / "coffee_scene.png")


if __name__ == "__main__":
    main()
