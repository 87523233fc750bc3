"""Readers on files in the public datasets' formats: ClearGrasp fixtures and a TransCG-layout set."""

import shutil

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from transdiff.data.cleargrasp import ClearGrasp
from transdiff.data.transcg import TransCG
from transdiff.io import DataFormatError, read_exr_depth


def _depth_normals(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Normals (3, H, W), OpenCV frame, facing the camera, from central differences of back-projected depth."""
    h, w = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij"
    )
    z = depth[0]
    points = torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    du = points[:, 1:-1, 2:] - points[:, 1:-1, :-2]
    dv = points[:, 2:, 1:-1] - points[:, :-2, 1:-1]
    n = torch.nn.functional.normalize(torch.linalg.cross(du, dv, dim=0), dim=0)
    n = torch.where(n[2:3] > 0, -n, n)
    out = torch.zeros(3, h, w)
    out[:, 1:-1, 1:-1] = n
    return out


def test_cleargrasp_real_fixture(fixtures_dir):
    dataset = ClearGrasp(fixtures_dir / "cleargrasp", "val", image_size=(240, 320), subsets=["real-val/*"])
    assert len(dataset) == 1 and dataset.subsets == ["real-val/d435"]
    sample = dataset[0]
    assert sample["sample_id"] == "real-val/d435/000000153"
    assert sample["rgb"].shape == (3, 240, 320) and 0 <= sample["rgb"].min() and sample["rgb"].max() <= 1
    # D435: fx = 921 at 1280 px wide -> 230.25 at 320; cx 642 -> (642.5) / 4 - 0.5
    torch.testing.assert_close(sample["K"][0, 0], torch.tensor(230.25))
    torch.testing.assert_close(sample["K"][0, 2], torch.tensor(642.5 / 4 - 0.5))
    gt, raw, mask = sample["gt_depth"], sample["raw_depth"], sample["mask"]
    valid_gt = gt[gt > 0]
    assert 0.3 < valid_gt.median() < 1.5  # metres
    # the fixture's README: raw depth lacks 58% of the glass pixels of frame 153
    glass = mask & (gt > 0)
    assert 0.45 < (raw[glass] == 0).float().mean() < 0.7
    # normals arrive in the OpenCV frame: they agree with the normals of the ground-truth depth
    normals = sample["normals"]
    derived = _depth_normals(gt, sample["K"])
    both = (gt[0] > 0) & (derived.norm(dim=0) > 0.5) & (normals.norm(dim=0) > 0.5)
    cosine = (normals * derived).sum(0)[both]
    assert cosine.median() > 0.8
    assert (sample["boundaries"] == -1).all()  # real sets have no boundary labels


def test_cleargrasp_synthetic_fixture(fixtures_dir):
    dataset = ClearGrasp(
        fixtures_dir / "cleargrasp", "val", image_size=(144, 256), subsets=["synthetic-val/*"]
    )
    sample = dataset[0]
    assert sample["rgb"].shape == (3, 144, 256)
    mask, gt, raw = sample["mask"], sample["gt_depth"], sample["raw_depth"]
    assert 0.01 < mask.float().mean() < 0.9
    # no sensor depth in the synthetic sets: the input is the ground truth with the objects deleted
    assert (raw[mask] == 0).all()
    torch.testing.assert_close(raw[~mask], gt[~mask])
    assert set(sample["boundaries"].unique().tolist()) <= {0, 1, 2} and (sample["boundaries"] == 1).any()
    # K from the camera's field of view (1.2113 rad across 1920 px)
    assert sample["K"][0, 0].item() == pytest.approx(256 / (2 * np.tan(1.2112585306167603 / 2)), rel=1e-4)
    derived = _depth_normals(gt, sample["K"])
    normals = sample["normals"]
    both = (derived.norm(dim=0) > 0.5) & (normals.norm(dim=0) > 0.5)
    assert (normals * derived).sum(0)[both].median() > 0.9


def test_cleargrasp_test_split_falls_back_to_validation_sets(fixtures_dir, caplog):
    dataset = ClearGrasp(fixtures_dir / "cleargrasp", "test")
    assert dataset.subsets == ["real-val/d435", "synthetic-val/square-plastic-bottle-val"]
    assert "no ClearGrasp test set" in caplog.text


def test_transcg_reader_splits_scales_and_intrinsics(transcg_root):
    root, written = transcg_root
    train = TransCG(root, "train", image_size=None)
    # scene1: D435 lists perspective 0 only, the L515 lists 0 and 1
    assert [f.sample_id for f in train.frames] == ["scene1/0/D435", "scene1/0/L515", "scene1/1/L515"]
    assert train.subsets == ["D435", "L515"]
    for index, (perspective, camera) in enumerate(((0, 1), (0, 2), (1, 2))):
        sample = train[index]
        gt, mask, K = written[(1, perspective, camera)]
        expected = np.where(gt >= 0.01, gt, 0).astype(np.float32)
        np.testing.assert_allclose(sample["gt_depth"][0].numpy(), expected, atol=1e-6)
        assert sample["gt_depth"][0, 0, 0] == 0  # 5 mm is below TransCG's 0.01 m
        np.testing.assert_array_equal(sample["mask"][0].numpy(), mask > 0)
        torch.testing.assert_close(sample["K"], torch.tensor(K, dtype=torch.float32))
    test = TransCG(root, "test", image_size=(48, 64), cameras=("D435",))
    assert [f.sample_id for f in test.frames] == ["scene2/0/D435"]
    sample = test[0]
    assert sample["rgb"].shape == (3, 48, 64)
    torch.testing.assert_close(sample["K"][0, 0], torch.tensor(50.0))
    torch.testing.assert_close(sample["K"][1, 2], torch.tensor((47.5 + 0.5) / 2 - 0.5))
    assert TransCG(root / "data", "val").frames == TransCG(root, "test").frames


def test_toy_set_is_read_by_the_cleargrasp_reader(toy_root):
    for split, count in (("train", 12), ("val", 4), ("test", 4)):
        dataset = ClearGrasp(toy_root, split, image_size=None)
        assert len(dataset) == count and dataset.subsets == [f"real-{split}/toy"]
    sample = ClearGrasp(toy_root, "train", image_size=None)[0]
    assert sample["mask"].any() and (sample["raw_depth"][sample["mask"]] == 0).any()


def test_train_frames_keeps_the_first_frames_or_a_range_of_the_train_split_only(toy_root):
    from functools import partial

    from transdiff.data.datamodule import DepthDataModule

    data = DepthDataModule(
        partial(ClearGrasp), str(toy_root), image_size=None, batch_size=1, num_workers=0, train_frames=5
    )
    seen = sorted(int(i) for batch in data.train_dataloader() for i in batch["index"])
    assert seen == [0, 1, 2, 3, 4]
    assert len(data.train_dataloader().dataset) == 5
    assert sum(len(b["index"]) for b in data.val_dataloader()) == 4  # val keeps its whole split
    held_apart = DepthDataModule(  # as Hydra passes it
        partial(ClearGrasp),
        str(toy_root),
        image_size=None,
        batch_size=1,
        num_workers=0,
        train_frames=OmegaConf.create([5, 9]),
    )
    assert sorted(int(i) for batch in held_apart.train_dataloader() for i in batch["index"]) == [5, 6, 7, 8]
    for too_many in (13, [5, 13]):
        with pytest.raises(ValueError, match="frames up to 13 but the train split .* has 12 frames"):
            DepthDataModule(
                partial(ClearGrasp), str(toy_root), image_size=None, train_frames=too_many
            ).train_dataloader()
    for bad in (0, True, [5, 5], [-1, 3], [1, 2, 3], [0.5, 3]):
        with pytest.raises(ValueError, match="positive number"):
            DepthDataModule(partial(ClearGrasp), str(toy_root), train_frames=bad)


# ---------------------------------------------------------------- bad input: each names the file and what to do


def test_missing_root(tmp_path):
    with pytest.raises(DataFormatError, match="does not exist.*data.root"):
        ClearGrasp(tmp_path / "nowhere", "test")


def test_root_without_the_layout(tmp_path):
    (tmp_path / "something.txt").write_text("not a dataset")
    with pytest.raises(DataFormatError, match="no test samples of ClearGrasp.*camera_intrinsics.yaml"):
        ClearGrasp(tmp_path, "test")
    with pytest.raises(DataFormatError, match="metadata.json: missing TransCG metadata"):
        TransCG(tmp_path, "train")


@pytest.fixture()
def toy_copy(toy_root, tmp_path):
    root = tmp_path / "toy"
    shutil.copytree(toy_root / "real-test", root / "real-test")
    return root, root / "real-test" / "toy"


def test_rgb_and_depth_of_different_sizes(toy_copy):
    from transdiff.io import write_exr

    root, folder = toy_copy
    write_exr(folder / "000000000-transparent-depth-img.exr", np.ones((10, 12), np.float32))
    with pytest.raises(DataFormatError, match=r"raw depth is 12x10 but the RGB image is 80x64"):
        ClearGrasp(root, "test")[0]


def test_depth_in_millimetres(toy_copy):
    from transdiff.io import write_exr

    root, folder = toy_copy
    depth = read_exr_depth(folder / "000000001-opaque-depth-img.exr")
    write_exr(folder / "000000001-opaque-depth-img.exr", depth * 1000, half=False)
    with pytest.raises(DataFormatError, match=r"000000001.*ground-truth depth.*looks like millimetres"):
        ClearGrasp(root, "test")[1]


@pytest.mark.parametrize("value", [0.0, np.nan])
def test_depth_all_zero_or_nan(toy_copy, value):
    from transdiff.io import write_exr

    root, folder = toy_copy
    write_exr(folder / "000000002-transparent-depth-img.exr", np.full((64, 80), value, np.float32))
    with pytest.raises(DataFormatError, match=r"000000002.*raw depth.*no valid pixel"):
        ClearGrasp(root, "test")[2]


@pytest.mark.parametrize(
    "name", ["000000003-opaque-depth-img.exr", "000000003-transparent-rgb-img.jpg", "000000003-mask.png"]
)
def test_unreadable_file(toy_copy, name):
    root, folder = toy_copy
    (folder / name).write_bytes(b"this is not an image")
    with pytest.raises(DataFormatError, match=rf"{name}: not a readable"):
        ClearGrasp(root, "test")[3]


def test_empty_and_missing_files(toy_copy):
    root, folder = toy_copy
    (folder / "000000000-mask.png").write_bytes(b"")
    with pytest.raises(DataFormatError, match="000000000-mask.png: file is empty"):
        ClearGrasp(root, "test")[0]
    (folder / "000000001-normals.exr").unlink()  # normals are optional for real sets
    assert ClearGrasp(root, "test")[1]["normals"].abs().sum() == 0
    (folder / "000000001-opaque-depth-img.exr").unlink()
    with pytest.raises(DataFormatError, match="000000001-opaque-depth-img.exr: file does not exist"):
        ClearGrasp(root, "test")[1]


def test_transcg_depth_that_is_not_uint16(transcg_root):
    import cv2

    root, _ = transcg_root
    view = root / "data" / "scene1" / "0"
    cv2.imwrite(str(view / "depth1.png"), np.full((96, 128), 200, np.uint8))
    with pytest.raises(DataFormatError, match="depth1.png: holds uint8 pixels, expected uint16"):
        TransCG(root, "train")[0]
