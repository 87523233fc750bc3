"""What a user waits for: ``transdiff-infer`` on the real D435 fixture frame, one frame and a folder of them.

Run: ``python benchmarks/bench_infer.py [--repeats 3] [--folder-frames 20] [--weights <folder>]`` (on an idle
machine; ``OMP_NUM_THREADS`` as for a user). Each timing is a fresh process, as a user starts it:

- *start-up*: ``python -c`` importing what ``transdiff-infer`` imports to complete and write a frame, and
  nothing else (the floor of any one-frame run);
- *one frame*: ``transdiff-infer --rgb ... --depth ... --intrinsics ... --out`` with default outputs, wall and
  peak RSS (``/usr/bin/time``'s when there, else the children's ``getrusage``);
- *folder*: ``transdiff-infer --folder`` over ``--folder-frames`` copies of the frame in ClearGrasp's layout:
  wall, and wall per frame once the first is done (start-up and the first frame's warm-up left out).

Medians of ``--repeats``; the fixture frame is ``$TRANSDIFF_FIXTURES`` or ``../shared/fixtures`` beside the
repository (``cleargrasp/real-val/d435``).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import fixtures_dir

FRAME = "000000153"
#: what transdiff-infer imports to complete a frame and write its files
STARTUP_IMPORTS = (
    "import transdiff.cli.infer, transdiff.inference.api, transdiff.inference.outputs; "
    "from transdiff.pipeline import TransDiffPipeline; TransDiffPipeline.from_pretrained({weights})"
)


def _run(command: list[str]) -> tuple[float, float | None]:
    """Wall seconds and peak RSS (MB, from GNU time where it is installed) of a command that must succeed."""
    gnu_time = shutil.which("time", path="/usr/bin")
    start = time.perf_counter()
    result = subprocess.run(
        [gnu_time, "-f", "%M", *command] if gnu_time else command, capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({result.returncode}):\n{result.stderr[-2000:]}")
    return wall, int(result.stderr.split()[-1]) / 1024.0 if gnu_time else None


def _folder_of_copies(source: Path, count: int, root: Path) -> Path:
    """``count`` copies of the fixture frame in ClearGrasp's real-frame layout (``<id>-transparent-...``)."""
    folder = root / "real-test" / "d435"
    folder.mkdir(parents=True)
    shutil.copy(source / "camera_intrinsics.yaml", folder)
    for index in range(count):
        for path in source.glob(f"{FRAME}-*"):
            shutil.copy(path, folder / path.name.replace(FRAME, f"{index:09d}"))
    return root


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--folder-frames", type=int, default=20, help="copies of the frame in the folder run")
    parser.add_argument("--weights", type=Path, help="a weights folder (default: the shipped one)")
    args = parser.parse_args(argv)
    source = fixtures_dir() / "cleargrasp" / "real-val" / "d435"
    if not (source / f"{FRAME}-transparent-rgb-img.jpg").is_file():
        parser.error(f"no real fixture frame at {source} (set TRANSDIFF_FIXTURES)")
    infer = [str(Path(sys.executable).with_name("transdiff-infer"))]
    if args.weights:
        infer += ["--weights", str(args.weights)]
    one = [
        "--rgb", str(source / f"{FRAME}-transparent-rgb-img.jpg"),
        "--depth", str(source / f"{FRAME}-transparent-depth-img.exr"),
        "--intrinsics", str(source / "camera_intrinsics.yaml"),
    ]  # fmt: skip
    weights = repr(str(args.weights)) if args.weights else ""
    rows = {"start-up": [], "one frame": [], "folder": [], "folder one": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = _folder_of_copies(source, args.folder_frames, tmp / "in")
        for repeat in range(args.repeats):
            rows["start-up"].append(_run([sys.executable, "-c", STARTUP_IMPORTS.format(weights=weights)]))
            rows["one frame"].append(_run([*infer, *one, "--out", str(tmp / f"one{repeat}")]))
            rows["folder one"].append(
                _run([*infer, "--folder", str(_folder_of_copies(source, 1, tmp / f"in1-{repeat}")),
                      "--out", str(tmp / f"folder1-{repeat}")])
            )  # fmt: skip
            rows["folder"].append(
                _run([*infer, "--folder", str(folder), "--out", str(tmp / f"folder{repeat}")])
            )
    median = {name: statistics.median(wall for wall, _ in runs) for name, runs in rows.items()}
    peak = {
        name: max((rss for _, rss in runs if rss is not None), default=None) for name, runs in rows.items()
    }
    peak = {name: "-" if rss is None else f"{rss:.0f}" for name, rss in peak.items()}
    per_frame = (median["folder"] - median["folder one"]) / (args.folder_frames - 1)
    print(f"transdiff-infer on the real D435 fixture frame {FRAME} (1280x720), median of {args.repeats}:\n")
    print("| run | wall (s) | peak RSS (MB) |\n|---|---:|---:|")
    print(f"| start-up: imports and model load | {median['start-up']:.2f} | {peak['start-up']} |")
    print(f"| one frame, default outputs | {median['one frame']:.2f} | {peak['one frame']} |")
    print(f"| --folder, {args.folder_frames} frames | {median['folder']:.2f} | {peak['folder']} |")
    print(f"| --folder, each frame after the first | {per_frame:.2f} | |")


if __name__ == "__main__":
    main()
