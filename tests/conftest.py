"""Shared test fixtures: the public-format sample files in ../shared/fixtures, generated toy and TransCG sets,
and a runner for the command-line entry points."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np
import pytest
import torch
from filelock import FileLock

from transdiff.cli.schemas import register

register()  # the Hydra schemas that conf/grasp.yaml and conf/generate.yaml name, as their apps do

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("TRANSDIFF_FIXTURES", REPO.parent / "shared" / "fixtures"))
T = TypeVar("T")

# `make test` runs the tests in pytest-xdist workers, one a core: each worker and the commands it starts then use
# their share of the cores, not all of them each (torch takes every core by default, and two such workers thrash)
if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    os.environ.setdefault(
        "OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))
    )
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


def build_once(tmp_path_factory, name: str, build: Callable[[Path], T]) -> T:
    """``build(folder)`` once per test run, however many xdist workers need it: the first builds it under a lock
    in the folder the workers share and pickles its result, the others wait for it and read that. Costly
    artefacts (trained toy stages, generated sets) are then made once, not once a worker."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return build(tmp_path_factory.mktemp(name))
    folder = tmp_path_factory.getbasetemp().parent / name
    result = folder / "built.pickle"
    with FileLock(f"{folder}.lock"):
        if not result.is_file():
            folder.mkdir(exist_ok=True)
            result.write_bytes(pickle.dumps(build(folder)))
    return pickle.loads(result.read_bytes())


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    if not (FIXTURES / "cleargrasp").is_dir():
        pytest.skip(
            f"public-format fixtures not found at {FIXTURES} (set TRANSDIFF_FIXTURES to their folder)"
        )
    return FIXTURES


@pytest.fixture(scope="session")
def toy_root(tmp_path_factory) -> Path:
    """A small toy set in ClearGrasp's real layout: 12 train, 4 val, 4 test frames at 80x64."""
    from transdiff.data.toy import ToySceneConfig, write_toy_cleargrasp

    return build_once(
        tmp_path_factory,
        "toy-cleargrasp",
        lambda root: write_toy_cleargrasp(
            root, {"train": 12, "val": 4, "test": 4}, seed=7, config=ToySceneConfig(80, 64)
        ),
    )


def write_transcg(root: Path, rng: np.random.Generator, size=(96, 128)) -> dict:
    """A TransCG-layout set: scene1 (train) and scene2 (test); per scene two perspectives, of which one is listed
    valid for the L515 only. Returns what was written, to check the reader against."""
    h, w = size
    data = root / "data"
    (data / "camera_intrinsics").mkdir(parents=True)
    K = {
        1: np.array([[100.0, 0, 63.5], [0, 101.0, 47.5], [0, 0, 1]]),
        2: np.array([[90.0, 0, 64.0], [0, 91.0, 48.0], [0, 0, 1]]),
    }
    np.save(data / "camera_intrinsics" / "1-camIntrinsics-D435.npy", K[1])
    np.save(data / "camera_intrinsics" / "2-camIntrinsics-L515.npy", K[2])
    json.dump(
        {"train": [1], "test": [2], "total_scenes": 2, "perspective_num": 2},
        open(data / "metadata.json", "w"),
    )
    written = {}
    for scene, split in ((1, "train"), (2, "test")):
        scene_dir = data / f"scene{scene}"
        meta = {"D435_valid_perspective_list": [0], "L515_valid_perspective_list": [0, 1], "split": split}
        for perspective in (0, 1):
            view = scene_dir / str(perspective)
            view.mkdir(parents=True)
            for camera, scale in ((1, 1000), (2, 4000)):
                gt = rng.uniform(0.4, 1.2, size).astype(np.float32)
                raw = gt.copy()
                mask = np.zeros(size, np.uint8)
                mask[h // 4 : h // 2, w // 4 : w // 2] = 1
                raw[mask > 0] = 0
                gt[0, 0] = 0.005  # below TransCG's 0.01 m: must be dropped
                cv2.imwrite(str(view / f"rgb{camera}.png"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
                cv2.imwrite(str(view / f"depth{camera}.png"), np.round(raw * scale).astype(np.uint16))
                cv2.imwrite(str(view / f"depth{camera}-gt.png"), np.round(gt * scale).astype(np.uint16))
                cv2.imwrite(str(view / f"depth{camera}-gt-mask.png"), mask)
                written[(scene, perspective, camera)] = (np.round(gt * scale) / scale, mask, K[camera])
        json.dump(meta, open(scene_dir / "metadata.json", "w"))
    return written


@pytest.fixture()
def transcg_root(tmp_path) -> tuple[Path, dict]:
    return tmp_path / "TransCG", write_transcg(tmp_path / "TransCG", np.random.default_rng(0))


def run_cli(module: str, *args: str, cwd: Path | None = None, check: bool = True, timeout: float = 300):
    """Run ``python -m transdiff.cli.<module> args`` as a user would; returns the CompletedProcess."""
    env = os.environ | {
        "PROJECT_ROOT": str(cwd or REPO),
        "WANDB_MODE": "offline",
        "WANDB_SILENT": "true",
        "HYDRA_FULL_ERROR": "1",
    }
    result = subprocess.run(
        [sys.executable, "-m", f"transdiff.cli.{module}", *args],
        cwd=cwd or REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and result.returncode != 0:
        raise AssertionError(
            f"{module} {' '.join(map(str, args))} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
        )
    return result


#: a TransDiff small enough for the toy set's 64x80 frames: a denoiser and a visual condition 4x narrower than
#: conf/model/transdiff.yaml's, which make a test's training and 20-step sampling several times cheaper
TINY_TRANSDIFF = [
    "model.denoiser.channels=32",
    "model.denoiser.num_blocks=1",
    "model.condition.channels=16",
    "model.condition.widths=[8,16,32,64]",
]


def toy_data_args(root: Path, batch_size: int = 4) -> list[str]:
    """The toy set at 64x80 (a multiple of the depth codec's downsampling), small batches, no workers."""
    return [
        "data=cleargrasp",
        f"data.root={root}",
        "data.image_size=[64,80]",
        f"data.batch_size={batch_size}",
        "data.eval_batch_size=3",
        "data.num_workers=0",
    ]


@pytest.fixture(scope="session")
def stage_runs(toy_root, tmp_path_factory) -> dict:
    """TransDiff's stages on the toy set, as a user runs them: geometry priors, depth autoencoder, the
    refined-depth cache, then the diffusion stage (2 epochs each, small networks). Returns their folders and
    best checkpoints."""
    return build_once(tmp_path_factory, "stages", lambda base: _train_stages(toy_root, base))


def _train_stages(toy_root: Path, base: Path) -> dict:
    quick = ["logger=csv", "trainer.max_epochs=2", "trainer.precision=32-true"]
    run_cli(
        "train",
        "experiment=priors",
        "model.net.widths=[8,16]",
        *toy_data_args(toy_root),
        *quick,
        f"hydra.run.dir={base / 'priors'}",
    )
    run_cli(
        "train", "experiment=autoencoder", *toy_data_args(toy_root), *quick, f"hydra.run.dir={base / 'ae'}"
    )
    runs = {"priors": base / "priors", "autoencoder": base / "ae"}
    checkpoints = {
        name: json.loads((run / "metrics.json").read_text())["best_checkpoint"] for name, run in runs.items()
    }
    links = [
        f"checkpoints.priors={checkpoints['priors']}",
        f"checkpoints.autoencoder={checkpoints['autoencoder']}",
    ]
    # the toy priors' probabilities sit near 0.5, where their half-precision copy flips mask and outline pixels
    # and the round outline's normals follow: off here, so that the weights tests compare weights (the shipped
    # priors in half and full precision give the same depth to 5 um on the grasp frames with it on)
    outline_off = "outline_band_px=0"
    run_cli(
        "refine",
        *toy_data_args(toy_root),
        *links,
        f"model.{outline_off}",
        f"out_dir={base / 'refined'}",
        f"hydra.run.dir={base / 'r'}",
    )
    run_cli(
        "train",
        "experiment=transdiff",
        *toy_data_args(toy_root),
        *links,
        *quick,
        *TINY_TRANSDIFF,
        f"model.refiner.{outline_off}",
        f"data.refined_cache={base / 'refined'}",
        "trainer.check_val_every_n_epoch=1",
        "model.num_samples=3",
        f"hydra.run.dir={base / 'transdiff'}",
    )
    runs |= {"refined": base / "refined", "transdiff": base / "transdiff"}
    checkpoints["transdiff"] = json.loads((base / "transdiff" / "metrics.json").read_text())[
        "best_checkpoint"
    ]
    return runs | {"links": links, "checkpoints": checkpoints}
