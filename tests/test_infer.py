"""transdiff-infer and transdiff.inference: a user's frames in, completed depth, point cloud, pictures, grasps out;
every bad input refused with a message that says what to pass, and nothing written."""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from conftest import run_cli
from transdiff.cli.infer import build_parser, intrinsics_from_args, main
from transdiff.geometry.camera import scale_intrinsics
from transdiff.inference import (
    FrameResult,
    RGBDFrame,
    check_intrinsics,
    fit_table_plane,
    infer_frame,
    plan_frame_grasps,
    read_depth,
    write_frame_outputs,
    write_intrinsics,
)
from transdiff.inference import outputs as outputs_module
from transdiff.io import DataFormatError, read_exr_depth, read_png, write_exr

QUICK = ["--num-inference-steps", "2", "--num-samples", "2"]
SAMPLE = "000000153"


@pytest.fixture(scope="module")
def checkpoints(stage_runs) -> dict:
    return stage_runs["checkpoints"]


@pytest.fixture(scope="module")
def pipeline(checkpoints):
    from transdiff.pipeline import TransDiffPipeline

    return TransDiffPipeline.from_checkpoint(
        checkpoints["transdiff"], checkpoints["priors"], num_inference_steps=2, num_samples=2
    )


def infer(capsys, *args: str) -> tuple[int, str]:
    """``transdiff-infer args`` in this process: (exit status, stdout + stderr)."""
    try:
        status = main([str(a) for a in args])
    except SystemExit as exit_:  # argparse's usage errors
        status = exit_.code
    captured = capsys.readouterr()
    return status, captured.out + captured.err


def plane_scene(size=(48, 64)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB, depth and K of a small frame: a table tilted about the camera's x axis, 0.6 m away at the image
    centre (1 / depth linear in the row: the plane 0.6^-1 z + 0.004 fy y = 1), a box on it, some holes."""
    h, w = size
    K = np.array([[60.0, 0.0, (w - 1) / 2], [0.0, 60.0, (h - 1) / 2], [0.0, 0.0, 1.0]])
    v = np.mgrid[0:h, 0:w][0]
    depth = (1.0 / (1.0 / 0.6 + 0.004 * (v - K[1, 2]))).astype(np.float32)
    depth[h // 3 : h // 2, w // 3 : w // 2] -= 0.05
    depth[::7, ::5] = 0.0
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return rgb, depth, K


@pytest.fixture()
def small_frame(tmp_path) -> dict:
    """Files of a 64x48 frame: rgb.png, depth.npy (metres), intrinsics.json; plus the arrays."""
    rgb, depth, K = plane_scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb[..., ::-1])
    np.save(tmp_path / "depth.npy", depth)
    write_intrinsics(tmp_path / "intrinsics.json", K, depth.shape)
    return {
        "rgb": tmp_path / "rgb.png",
        "depth": tmp_path / "depth.npy",
        "K": tmp_path / "intrinsics.json",
    } | {"arrays": (rgb, depth, K)}


def test_cli_on_the_cleargrasp_fixture_writes_every_output(fixtures_dir, checkpoints, tmp_path):
    """The console entry point on ClearGrasp's real files: every output at the input's 1280x720."""
    folder = fixtures_dir / "cleargrasp" / "real-val" / "d435"
    out = tmp_path / "out"
    result = run_cli(
        "infer",
        "--checkpoint", checkpoints["transdiff"], "--priors-checkpoint", checkpoints["priors"],
        "--rgb", folder / f"{SAMPLE}-transparent-rgb-img.jpg",
        "--depth", folder / f"{SAMPLE}-transparent-depth-img.exr",
        "--intrinsics", folder / "camera_intrinsics.yaml",
        "--out", out, *QUICK, "--image-size", "120", "160", "--grasps",
    )  # fmt: skip
    assert f"in {out}" in result.stdout
    names = {p.name for p in out.iterdir()}
    assert names == {
        *(f"{kind}.{ext}" for kind in ("depth", "uncertainty") for ext in ("exr", "npy", "png")),
        "cloud.ply", "panel.png", "grasps.json", "frame.json",
    }  # fmt: skip
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a staging folder was left behind"
    depth = np.load(out / "depth.npy")
    assert depth.shape == (720, 1280) and np.isfinite(depth).all()
    np.testing.assert_allclose(read_exr_depth(out / "depth.exr"), depth, atol=1e-6)
    millimetres = read_png(out / "depth.png", np.uint16)
    np.testing.assert_allclose(millimetres / 1000.0, depth, atol=6e-4)
    assert np.load(out / "uncertainty.npy").shape == (720, 1280)
    cloud = trimesh.load(out / "cloud.ply")
    assert isinstance(cloud, trimesh.PointCloud) and len(cloud.vertices) == int((depth > 0).sum())
    assert cloud.colors.shape == (len(cloud.vertices), 4)
    # the first valid pixel (row-major) is back-projected with the input K
    v, u = np.argwhere(depth > 0)[0]
    z = depth[v, u]
    np.testing.assert_allclose(cloud.vertices[0], [(u - 642) / 921 * z, (v - 359) / 921 * z, z], rtol=1e-5)
    assert "0 to 0.05 m" in Image.open(out / "uncertainty.png").text["Description"]
    assert Image.open(out / "uncertainty.png").size == (1280, 720)
    summary = json.loads((out / "frame.json").read_text())
    assert summary["size"] == [720, 1280] and summary["K"][0] == [921.0, 0.0, 642.0]
    assert summary["points"] == len(cloud.vertices) and summary["num_inference_steps"] == 2
    grasps = json.loads((out / "grasps.json").read_text())
    assert len(grasps["rows"]) == len(grasps["grasps"]) == summary["grasps"]
    assert np.asarray(grasps["table_world_from_camera"]).shape == (4, 4)


@pytest.mark.parametrize("layout", ["cleargrasp", "transcg"])
def test_folder_mode_reads_either_layout(layout, request, tmp_path, capsys):
    """Folders in ClearGrasp's (the fixtures: one real, one synthetic frame) or TransCG's layout, detected."""
    if layout == "cleargrasp":
        root = request.getfixturevalue("fixtures_dir") / "cleargrasp"
    else:
        root = request.getfixturevalue("transcg_root")[0]
    checkpoints = request.getfixturevalue("checkpoints")  # after the fixtures' skip: it trains models
    expected = (
        {"real-val__d435__000000153", "synthetic-val__square-plastic-bottle-val__000000000"}
        if layout == "cleargrasp"
        else {f"scene{s}__{p}__{c}" for s in (1, 2) for p, c in ((0, "D435"), (0, "L515"), (1, "L515"))}
    )
    out = tmp_path / "out"
    status, text = infer(
        capsys, "--checkpoint", checkpoints["transdiff"], "--folder", root, "--out", out,
        "--formats", "npy", "--num-inference-steps", "1", "--num-samples", "1", "--image-size", "32", "48",
    )  # fmt: skip
    assert status == 0, text
    assert {p.name for p in out.iterdir()} == expected
    for name in expected:
        files = {p.name for p in (out / name).iterdir()}
        # one sample: the refined depth's uncertainty alone
        assert files == {"depth.npy", "uncertainty.npy", "frame.json"}
        summary = json.loads((out / name / "frame.json").read_text())
        assert np.load(out / name / "depth.npy").shape == tuple(summary["size"])
    if layout == "transcg":
        assert summary["size"] == [96, 128]


def test_a_capture_folder_needs_no_ground_truth_and_a_bad_frame_is_skipped_with_a_report(
    checkpoints, transcg_root, tmp_path, capsys
):
    """TransCG's layout without its -gt files (a user's own capture) completes; one empty depth image among the
    frames is reported before the model runs and skipped, the other frames are written, the summary names the
    failed frame and the status is 2; --overwrite with fewer formats replaces each frame's folder whole."""
    root, _ = transcg_root
    for gt in root.rglob("depth*-gt*.png"):
        gt.unlink()
    run = ["--checkpoint", checkpoints["transdiff"], "--folder", root, "--num-inference-steps", "1"]
    run += ["--num-samples", "1"]
    status, text = infer(capsys, *run, "--formats", "npy,png", "--out", tmp_path / "ok")
    assert status == 0, text
    assert len(list((tmp_path / "ok").glob("*/depth.npy"))) == 6
    status, text = infer(capsys, *run, "--formats", "npy", "--out", tmp_path / "ok", "--overwrite")
    assert status == 0, text
    for folder in (tmp_path / "ok").iterdir():
        assert {p.name for p in folder.iterdir()} == {"depth.npy", "uncertainty.npy", "frame.json"}
    view = root / "data" / "scene2" / "1" / "depth2.png"
    cv2.imwrite(str(view), np.zeros((96, 128), np.uint16))
    status, text = infer(capsys, *run, "--formats", "npy", "--out", tmp_path / "bad")
    assert status == 2, text
    report = "skipping frame scene2/1/L515: depth holds no valid pixel"
    assert report in text
    assert (
        "outputs of 5 frame(s)" in text
        and "1 frame(s) failed to read and were skipped: scene2/1/L515" in text
    )
    assert len(list((tmp_path / "bad").glob("*/depth.npy"))) == 5
    assert not (tmp_path / "bad" / "scene2__1__L515").exists()
    status, text = infer(capsys, *run, "--out", tmp_path / "ok")
    assert status == 2 and "is not empty: pass another folder, or --overwrite" in text


def test_a_folder_of_only_unreadable_frames_loads_no_model_and_writes_nothing(transcg_root, tmp_path, capsys):
    root, _ = transcg_root
    for depth in root.rglob("depth[12].png"):
        cv2.imwrite(str(depth), np.zeros((96, 128), np.uint16))
    out = tmp_path / "out"
    status, text = infer(
        capsys, "--checkpoint", tmp_path / "never-loaded.ckpt", "--folder", root, "--out", out
    )
    assert status == 2 and "none of its 6 frames could be read" in text, text
    assert text.count("skipping frame") == 6 and "never-loaded" not in text
    assert not out.exists()


def _bad(name: str, tmp_path, frame: dict) -> list[str]:
    """The arguments of one bad input; the checkpoint is never reached (inputs are checked first)."""
    rgb, depth, K = frame["arrays"]
    source = ["--rgb", frame["rgb"], "--depth", frame["depth"], "--intrinsics", frame["K"]]
    bad = tmp_path / "bad.npy"
    if name == "size mismatch":
        np.save(bad, depth[::2, ::2])
    elif name in ("millimetres as metres", "metres with a mm scale"):
        np.save(bad, depth * (1000 if name == "millimetres as metres" else 1))
    elif name == "NaN":
        np.save(bad, np.where(depth > 0.6, np.nan, depth))
    elif name == "multi-channel EXR":
        bad = tmp_path / "bad.exr"
        write_exr(bad, np.stack([depth, depth * 0 + 0.5, depth], axis=-1), half=False)
    elif name == "empty depth":
        np.save(bad, np.zeros_like(depth))
    elif name == "png without a scale":
        bad = tmp_path / "bad.png"
        cv2.imwrite(str(bad), np.round(depth * 1000).astype(np.uint16))
    elif name in ("8-bit PNG", "8-bit PNG with a scale"):
        bad = tmp_path / "bad.png"
        cv2.imwrite(str(bad), np.round(depth * 100).astype(np.uint8))
        if name == "8-bit PNG with a scale":
            return [*source[:2], "--depth", bad, *source[4:], "--depth-scale", "0.01"]
    elif name == "PNG whose channels differ":
        bad = tmp_path / "bad.png"
        millimetres = np.round(depth * 1000).astype(np.uint16)
        cv2.imwrite(str(bad), np.stack([millimetres, millimetres // 2, millimetres // 2], axis=-1))
        return [*source[:2], "--depth", bad, *source[4:], "--depth-scale", "0.001"]
    elif name == "folder in no layout":
        (tmp_path / "captures").mkdir()
        return ["--folder", tmp_path / "captures"]
    elif name == "missing intrinsics":
        return source[:4]
    elif name == "inconsistent intrinsics":
        write_intrinsics(bad := tmp_path / "wrong.json", K, (70, 100))
        return [*source[:4], "--intrinsics", bad]
    elif name == "principal point outside":
        return [*source[:4], "--fx", "60", "--fy", "60", "--cx", "48", "--cy", "64"]
    elif name == "principal point outside, file without size":
        (bad := tmp_path / "off-centre.json").write_text(
            json.dumps({"fx": 60, "fy": 60, "cx": 200, "cy": 30})
        )
        return [*source[:4], "--intrinsics", bad]
    else:
        return source
    scale = ["--depth-scale", "0.001"] if name == "metres with a mm scale" else []
    return [*source[:2], "--depth", bad, *source[4:], *scale]


BAD_INPUTS = {
    "size mismatch": "the RGB image is 64x48 but the depth",
    "millimetres as metres": "looks like millimetres: pass --depth-scale 0.001",
    "metres with a mm scale": "looks like metres already: pass --depth-scale 1",
    "NaN": "NaN/inf pixels; mark missing depth with 0, or pass --nan-as-missing",
    "empty depth": "depth holds no valid pixel",
    "multi-channel EXR": "the EXR holds 3 different channels; pass a depth EXR with one channel",
    "png without a scale": "a 16-bit PNG depth needs --depth-scale",
    "8-bit PNG": "an 8-bit PNG cannot hold metric depth (256 levels); pass a 16-bit PNG with --depth-scale, "
    "or an EXR or NPY in metres",
    "8-bit PNG with a scale": "an 8-bit PNG cannot hold metric depth",
    "PNG whose channels differ": "the PNG holds 3 channels that differ; pass the depth as a single-channel 16-bit "
    "PNG",
    "missing intrinsics": "missing intrinsics: pass --intrinsics FILE",
    "folder in no layout": "holds neither TransCG's metadata.json nor frames in ClearGrasp's layout",
    "inconsistent intrinsics": "intrinsics are for 100x70 images but the frame is 64x48, which is not an integer-ratio",
    "principal point outside": "principal point (cx, cy) = (48, 64) lies outside the 64x48 frame",
    "principal point outside, file without size": "off-centre.json: principal point (cx, cy) = (200, 30) lies "
    "outside the 64x48 frame, the size they are taken to be for (they give none)",
}


@pytest.mark.parametrize("name", BAD_INPUTS)
def test_bad_input_is_refused_with_its_message_and_nothing_written(name, small_frame, tmp_path, capsys):
    out = tmp_path / "out"
    args = _bad(name, tmp_path, small_frame)
    status, text = infer(capsys, "--checkpoint", tmp_path / "never-loaded.ckpt", *args, "--out", out)
    assert status == 2
    assert BAD_INPUTS[name] in text
    assert not out.exists()


def test_bad_checkpoints_are_refused(checkpoints, small_frame, tmp_path, capsys):
    source = ["--rgb", small_frame["rgb"], "--depth", small_frame["depth"], "--intrinsics", small_frame["K"]]
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"PK\x03\x04 truncated")
    future = tmp_path / "future.ckpt"
    stored = torch.load(checkpoints["transdiff"], map_location="cpu", weights_only=False)
    stored["transdiff"]["format"] = 999
    torch.save(stored, future)
    cases = {
        future: "checkpoint format 999 but this version reads format",
        checkpoints["priors"]: "is a 'priors' checkpoint, expected a 'transdiff' one",
        corrupt: "not a readable checkpoint",
        tmp_path / "missing.ckpt": "missing.ckpt: file does not exist",
    }
    for checkpoint, message in cases.items():
        out = tmp_path / "out"
        status, text = infer(capsys, "--checkpoint", checkpoint, *source, "--out", out)
        assert (
            status == 2 and message in text and "--checkpoint takes the checkpoint of a TransDiff run" in text
        ), text
        assert not out.exists()
    size = ["--image-size", "30", "45"]
    status, text = infer(capsys, "--checkpoint", checkpoints["transdiff"], *source, "--out", out, *size)
    assert status == 2 and "--image-size: image size (30, 45) is not divisible" in text, text
    assert not out.exists()


def test_intrinsics_round_trip_through_every_format(tmp_path):
    K = np.array([[600.5, 0.0, 319.5], [0.0, 601.25, 239.75], [0.0, 0.0, 1.0]])
    size = (480, 640)
    parser = build_parser()
    common = ["--checkpoint", "x", "--rgb", "x", "--depth", "x", "--out", "x"]
    for suffix in (".yaml", ".npy", ".json"):
        path = write_intrinsics(tmp_path / f"camera{suffix}", K, size)
        read, read_size = intrinsics_from_args(parser.parse_args([*common, "--intrinsics", str(path)]))
        np.testing.assert_array_equal(read, K)
        assert read_size == (None if suffix == ".npy" else size)
    flags = [
        f"--{n}={v!r}" for n, v in zip(("fx", "fy", "cx", "cy"), (600.5, 601.25, 319.5, 239.75), strict=True)
    ]
    np.testing.assert_array_equal(intrinsics_from_args(parser.parse_args([*common, *flags]))[0], K)
    (tmp_path / "matrix.json").write_text(json.dumps({"K": K.tolist()}))
    args = parser.parse_args([*common, "--intrinsics", str(tmp_path / "matrix.json")])
    assert intrinsics_from_args(args)[1] is None
    np.testing.assert_array_equal(intrinsics_from_args(args)[0], K)


def test_intrinsics_of_an_integer_ratio_resize_are_scaled_with_a_warning(caplog):
    K = np.array([[921.0, 0.0, 642.0], [0.0, 921.0, 359.0], [0.0, 0.0, 1.0]])
    with caplog.at_level(logging.WARNING):
        scaled = check_intrinsics(K, (360, 640), (720, 1280))
    np.testing.assert_allclose(scaled, scale_intrinsics(K, (720, 1280), (360, 640)))
    assert "scaled to the 640x360 frame" in caplog.text
    with pytest.raises(DataFormatError, match="not an integer-ratio resize"):
        check_intrinsics(K, (480, 640), (720, 1280))
    with pytest.raises(DataFormatError, match="focal lengths must be positive"):
        check_intrinsics(K * [[-1], [1], [1]], (720, 1280))


def test_nan_as_missing_becomes_holes_with_a_warning(tmp_path, caplog):
    np.save(tmp_path / "d.npy", np.array([[0.5, np.nan], [np.inf, 0.7]], np.float32))
    with caplog.at_level(logging.WARNING):
        depth = read_depth(tmp_path / "d.npy", nan_as_missing=True)
    np.testing.assert_array_equal(depth, np.array([[0.5, 0.0], [0.0, 0.7]], np.float32))
    assert "2 NaN/inf depth pixels treated as missing" in caplog.text


def test_infer_frame_returns_outputs_at_the_input_size(pipeline):
    rgb, depth, K = plane_scene((90, 120))
    result = infer_frame(pipeline, rgb, depth, K, image_size=(64, 80))
    assert result.depth.shape == result.uncertainty.shape == result.priors["mask_prob"].shape == (90, 120)
    assert result.priors["normals"].shape == (90, 120, 3)
    np.testing.assert_array_equal(result.K, K)
    working = pipeline(rgb, depth, K, image_size=(64, 80))["depth"]
    assert np.isin(result.depth, working).all(), "depth is resized by nearest neighbour, never interpolated"


def test_without_the_uncertainty_the_depth_is_the_same_and_no_eigenmode_is_sought(
    pipeline, checkpoints, small_frame, tmp_path, capsys, monkeypatch
):
    """``uncertainty=False`` (``--no-uncertainty``): the same depth, no uncertainty output of any kind (not the
    chains' spread either), and the refiner never asked for the energy's spread."""
    import transdiff.models.cleargrasp as cleargrasp

    rgb, depth, K = plane_scene((90, 120))
    with_it = pipeline(rgb, depth, K, image_size=(64, 80))
    assert "uncertainty" in with_it and pipeline.settings.num_samples == 2

    def no_spread(*args, **kwargs):
        raise AssertionError("the refined depth's spread was computed")

    monkeypatch.setattr(cleargrasp, "posterior_std", no_spread)
    monkeypatch.setattr(cleargrasp, "complete_depth_with_std", no_spread)
    without = pipeline.with_settings(uncertainty=False)(rgb, depth, K, image_size=(64, 80))
    assert "uncertainty" not in without
    np.testing.assert_array_equal(without["depth"], with_it["depth"])
    np.testing.assert_array_equal(without["refined_depth"], with_it["refined_depth"])
    # a test module's depth-only step asks for none either, whatever the settings
    from transdiff.data.sample import build_sample, resize_sample
    from transdiff.experiment import PipelineEvaluation

    sample = build_sample(
        rgb=rgb.astype(np.float32) / 255,
        raw_depth=depth,
        gt_depth=None,
        mask=np.zeros(depth.shape, bool),
        K=K.astype(np.float32),
        sample_id="f",
        subset="f",
    )
    batch = {
        k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in resize_sample(sample, (64, 80)).items()
    }
    depth_only = PipelineEvaluation(pipeline).predict_depth(batch)
    np.testing.assert_array_equal(depth_only[0, 0].numpy(), with_it["depth"])
    out = tmp_path / "out"
    status, _ = infer(
        capsys, "--checkpoint", checkpoints["transdiff"], "--priors-checkpoint", checkpoints["priors"],
        "--rgb", small_frame["rgb"], "--depth",
        small_frame["depth"], "--intrinsics", small_frame["K"], "--out", out, "--no-uncertainty", *QUICK,
    )  # fmt: skip
    assert status == 0
    assert not [p.name for p in out.iterdir() if p.name.startswith("uncertainty")]
    summary = json.loads((out / "frame.json").read_text())
    assert summary["uncertainty"] is False and summary["uncertainty_png"] is None


def test_checkpoints_record_their_training_resolution(pipeline):
    """The toy stages train at 64x80: inference then runs there unless told otherwise."""
    assert pipeline.model.image_size == (64, 80)
    rgb, depth, K = plane_scene((90, 120))
    default = infer_frame(pipeline, rgb, depth, K)
    np.testing.assert_array_equal(default.depth, infer_frame(pipeline, rgb, depth, K, (64, 80)).depth)


@pytest.mark.parametrize("margin", [None, 0, 3])
def test_keep_raw_outside_mask_restores_the_sensor_depth_off_the_glass(pipeline, checkpoints, margin):
    """Beyond the predicted glass grown by the margin (working-resolution px: the refiner's mask dilation unless
    given), the sensor's own pixels at the input's resolution, where twice as many px make the same margin."""
    from transdiff.models.cleargrasp import dilated_mask
    from transdiff.pipeline import TransDiffPipeline

    keeping = TransDiffPipeline.from_checkpoint(
        checkpoints["transdiff"],
        checkpoints["priors"],
        num_inference_steps=2,
        num_samples=2,
        keep_raw_outside_mask=True,
        keep_raw_margin_px=margin,
    )
    expected_margin = pipeline.model.refiner.mask_dilation_px if margin is None else margin
    assert keeping.settings.keep_raw_margin_px == expected_margin
    rgb, depth, K = plane_scene((128, 160))  # twice the working size: the sensor's own pixels come back
    depth[40:60, 60:80] = 0.0  # a hole: no sensor depth to keep there
    plain, kept = (
        infer_frame(pipeline, rgb, depth, K, (64, 80)),
        infer_frame(keeping, rgb, depth, K, (64, 80)),
    )
    mask = torch.from_numpy(plain.priors["mask_prob"])[None, None]
    glass = dilated_mask(mask, 2 * expected_margin, keeping.glass_threshold)[0, 0].numpy()
    keep = ~glass & (depth > 0)
    assert keep.any() and (~keep).any()
    np.testing.assert_array_equal(kept.depth[keep], depth[keep])
    assert (kept.uncertainty[keep] == 0).all()
    assert not np.array_equal(kept.depth[glass], depth[glass])  # within the margin: the completion
    hole = np.s_[40:60, 60:80]  # nothing to keep there at either resolution: the completion shows through
    np.testing.assert_array_equal(kept.depth[hole], plain.depth[hole])


def test_bf16_inference_follows_float32_closely(pipeline, checkpoints):
    from transdiff.pipeline import TransDiffPipeline

    bf16 = TransDiffPipeline.from_checkpoint(
        checkpoints["transdiff"],
        checkpoints["priors"],
        num_inference_steps=2,
        num_samples=2,
        precision="bf16",
    )
    rgb, depth, K = plane_scene((64, 80))
    full, half = pipeline(rgb, depth, K, image_size=(64, 80)), bf16(rgb, depth, K, image_size=(64, 80))
    assert half["depth"].dtype == np.float32
    # metres; bf16 keeps ~3 significant digits. The median: the toy priors' probabilities sit near 0.5, where
    # bf16 flips mask pixels and the global optimization fills those otherwise (a mean 1.2 cm off was measured)
    assert np.median(np.abs(half["depth"] - full["depth"])) < 0.01
    with pytest.raises(ValueError, match="precision must be one of"):
        TransDiffPipeline(pipeline.model, precision="16")


def test_the_table_is_the_dominant_plane():
    _, depth, K = plane_scene()
    plane = fit_table_plane(depth, K)
    normal = -np.array([0.0, 0.004 * K[1, 1], 1.0 / 0.6])  # toward the camera, at the origin
    length = np.linalg.norm(normal)  # the plane normal . p + 1 = 0, scaled to a unit normal
    np.testing.assert_allclose(plane, [*(normal / length), 1.0 / length], atol=1e-4)


def test_grasps_on_the_fixture_depth_are_in_the_camera_frame(fixtures_dir):
    """On ClearGrasp's opaque depth of the real sample: the table found, grasps on the bottles lying on it."""
    from transdiff.data.cleargrasp import ClearGrasp

    sample = ClearGrasp(fixtures_dir / "cleargrasp", "val", (240, 320), subsets=["real-val/*"])[0]
    depth, K = sample["gt_depth"][0].numpy(), sample["K"].numpy().astype(np.float64)
    plan, world_from_camera = plan_frame_grasps(depth, K)
    assert 0.3 < (world_from_camera @ [0, 0, 0, 1])[2] < 0.8, "the camera is 0.3-0.8 m above the table"
    assert len(plan.grasps) > 0
    assert np.all((plan.grasps[:, 15] > 0.3) & (plan.grasps[:, 15] < 0.8)), "camera-frame z of the grasps"


def test_a_failing_output_leaves_nothing_behind(tmp_path, monkeypatch):
    rgb, depth, K = plane_scene()
    frame = RGBDFrame("f", rgb.astype(np.float32) / 255, depth, K)
    result = FrameResult(depth=depth, uncertainty=np.full_like(depth, 0.01), K=K)

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(outputs_module, "write_ply", broken)
    with pytest.raises(OSError, match="disk full"):
        write_frame_outputs(tmp_path / "out", frame, result)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    files = write_frame_outputs(tmp_path / "out", frame, result, formats=("png", "ply"))
    assert {p.name for p in files} == {"depth.png", "cloud.ply", "frame.json"}
    assert all(p.is_file() for p in files) and list(tmp_path.iterdir()) == [tmp_path / "out"]
