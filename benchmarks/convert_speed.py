"""Conversion speed and size of the three dataset formats, measured side by side on the same episodes.

Collects one scripted MetaWorld dataset with a camera (HDF5), then converts it to MCAP and LeRobot and
back, and prints agent steps per second for each conversion, the bytes on disk of each format, and the
time to read every episode back. Each conversion runs `--repeats` times (fresh output each time); the
median is reported. Imports (torch/lerobot ≈ 5 s) are done before timing.

    python benchmarks/convert_speed.py [--episodes 10] [--image-size 128] [--repeats 3]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="mw/reach-v3")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    import lerobot.datasets.lerobot_dataset  # noqa: F401  (import cost out of the timings)

    from dcwm_pipeline.collect import CollectConfig, collect
    from dcwm_pipeline.data import open_dataset
    from dcwm_pipeline.data.convert import convert_dataset
    from dcwm_pipeline.data.summary import dataset_size

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = collect(
            CollectConfig(
                task=args.task,
                episodes=args.episodes,
                formats=("hdf5",),
                out=str(tmp),
                cameras=("corner2",),
                image_size=args.image_size,
            )
        ).paths[0]
        with open_dataset(src) as reader:
            steps = sum(reader.episode(i).length for i in range(len(reader)))
        made = {"hdf5": src}
        print(
            f"{args.episodes} episodes of {args.task}, {steps} steps, camera corner2 at {args.image_size} px, median "
            f"of {args.repeats}"
        )
        print(f"{'conversion':<22}{'steps/s':>10}{'seconds':>10}")
        for source, target in (
            ("hdf5", "mcap"),
            ("hdf5", "lerobot"),
            ("lerobot", "hdf5"),
            ("lerobot", "mcap"),
            ("mcap", "lerobot"),
        ):
            out = tmp / f"{source}_to.{target}"

            def run(source=source, target=target, out=out) -> None:
                convert_dataset(made[source], target, out, overwrite=True)

            seconds = timed(run, args.repeats)
            made.setdefault(target, out)
            print(f"{source + ' → ' + target:<22}{steps / seconds:>10.0f}{seconds:>10.2f}")
        print(f"{'format':<22}{'bytes':>12}{'ratio':>8}{'read all s':>12}")
        for fmt, path in made.items():

            def read(path=path) -> None:
                with open_dataset(path) as reader:
                    for i in range(len(reader)):
                        reader.episode(i)

            size = dataset_size(path)
            print(f"{fmt:<22}{size:>12}{size / dataset_size(src):>8.2f}{timed(read, args.repeats):>12.2f}")
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
