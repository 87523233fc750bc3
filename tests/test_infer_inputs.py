"""transdiff-infer's reading and writing under the inputs a user gets wrong: depth PNGs of the wrong kind,
intrinsics that give no image size, an --out that cannot be written, a run killed midway, --overwrite with fewer
formats, and the permissions of what is written."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import cv2
import numpy as np
import pytest

from test_infer import infer, plane_scene
from transdiff.cli.infer import build_parser, check_arguments
from transdiff.inference import FrameResult, RGBDFrame, read_depth, read_frame, write_frame_outputs
from transdiff.inference.folders import (
    OUTPUT_FORMATS,
    is_stale_staging,
    remove_stale_staging,
    staged_directory,
    why_not_replaceable,
    why_unwritable,
)
from transdiff.io import DataFormatError, read_png, write_atomic


@pytest.fixture()
def millimetres() -> np.ndarray:
    return np.round(plane_scene()[1] * 1000).astype(np.uint16)


@pytest.fixture()
def small_frame_files(tmp_path) -> list[str]:
    """--rgb, --depth and --fx --fy --cx --cy of a 64x48 frame."""
    rgb, depth, K = plane_scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    np.save(tmp_path / "depth.npy", depth)
    flags = ["--fx", K[0, 0], "--fy", K[1, 1], "--cx", K[0, 2], "--cy", K[1, 2]]
    return ["--rgb", tmp_path / "rgb.png", "--depth", tmp_path / "depth.npy", *map(str, flags)]


def test_a_png_depth_whose_channels_differ_is_refused_and_one_whose_channels_agree_is_read(
    millimetres, tmp_path
):
    differing, agreeing = tmp_path / "differing.png", tmp_path / "agreeing.png"
    cv2.imwrite(str(differing), np.stack([millimetres, millimetres // 2, millimetres // 2], axis=-1))
    cv2.imwrite(str(agreeing), np.stack([millimetres] * 3, axis=-1))
    with pytest.raises(
        DataFormatError, match="holds 3 channels that differ; pass the depth as a single-channel"
    ):
        read_depth(differing, 0.001)
    np.testing.assert_allclose(read_depth(agreeing, 0.001), millimetres * 0.001, rtol=1e-6)
    # the datasets' mask and label readers keep reading channel 0
    np.testing.assert_array_equal(read_png(differing), millimetres)


def test_an_8_bit_png_depth_gets_one_message_that_says_what_to_pass(millimetres, tmp_path):
    path = tmp_path / "depth.png"
    cv2.imwrite(str(path), (millimetres // 10).astype(np.uint8))
    for scale in (None, 0.01):
        with pytest.raises(DataFormatError) as refused:
            read_depth(path, scale)
        assert str(refused.value) == (
            f"{path}: an 8-bit PNG cannot hold metric depth (256 levels); pass a 16-bit PNG with --depth-scale, "
            "or an EXR or NPY in metres"
        )


def test_intrinsics_without_an_image_size_are_checked_against_the_image(tmp_path):
    rgb, depth, K = plane_scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    np.save(tmp_path / "depth.npy", depth)
    for bad, message in (
        (
            [[60.0, 0.0, 31.5], [0.0, 60.0, 48.0], [0.0, 0.0, 1.0]],
            r"cy\) = \(31.5, 48\) lies outside the 64x48",
        ),
        ([[-60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]], "focal lengths must be positive"),
    ):
        source = str(tmp_path / "camera.json")
        with pytest.raises(DataFormatError, match=f"^{source}: .*{message}"):
            read_frame(tmp_path / "rgb.png", tmp_path / "depth.npy", np.array(bad), intrinsics_source=source)
    np.testing.assert_array_equal(read_frame(tmp_path / "rgb.png", tmp_path / "depth.npy", K).K, K)


def _frame_and_result() -> tuple[RGBDFrame, FrameResult]:
    rgb, depth, K = plane_scene()
    return RGBDFrame("f", rgb.astype(np.float32) / 255, depth, K), FrameResult(
        depth=depth, uncertainty=np.full_like(depth, 0.01), K=K
    )


@pytest.mark.parametrize("umask", [0o022, 0o027], ids=oct)
def test_outputs_get_the_permissions_the_umask_gives(umask, tmp_path):
    previous = os.umask(umask)
    try:
        files = write_frame_outputs(tmp_path / "out", *_frame_and_result())
        single = write_atomic(tmp_path / "notes.txt", lambda tmp: tmp.write_text("x"))
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o777 & ~umask
    for path in [*files, single]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask, path.name


def _parse(*args) -> list[str]:
    """``check_arguments`` of a folder run into ``args``'s --out: the checks made before anything is read."""
    parser = build_parser()
    return check_arguments(parser, parser.parse_args(["--folder", "captures", *map(str, args)]))


def test_an_out_below_a_file_is_refused_before_the_model_loads(small_frame_files, tmp_path, capsys):
    (tmp_path / "a-file").write_text("not a folder")
    out = tmp_path / "a-file" / "completed"
    status, text = infer(
        capsys, "--checkpoint", tmp_path / "never-loaded.ckpt", *small_frame_files, "--out", out
    )
    assert status == 2 and "never-loaded" not in text, text
    assert (
        f"--out {out}: cannot write the outputs there ({tmp_path / 'a-file'} is a file, not a folder)" in text
    )
    assert "pass an --out in a folder you can write to" in text


def test_an_out_in_a_read_only_folder_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    assert why_unwritable(tmp_path / "new" / "folder") == f"{tmp_path} is not writable by this user"
    with pytest.raises(SystemExit):
        _parse("--out", tmp_path / "new")
    assert f"--out {tmp_path / 'new'}: cannot write the outputs there" in capsys.readouterr().err


def test_an_uncertainty_weight_without_the_uncertainty_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _parse("--out", tmp_path / "new", "--no-uncertainty", "--uncertainty-weight", "2")
    assert (
        "--uncertainty-weight penalises the uncertainty that --no-uncertainty skips"
        in capsys.readouterr().err
    )
    assert _parse("--out", tmp_path / "new", "--no-uncertainty")  # alone it is a setting like any other


def test_a_negative_eta_is_refused_before_the_model_loads(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _parse("--out", tmp_path / "new", "--eta", "-0.5")
    assert "--eta must be >= 0" in capsys.readouterr().err
    assert _parse("--out", tmp_path / "new", "--eta", "1")  # a positive one is a setting like any other


def test_an_uncertainty_file_asked_for_without_the_uncertainty_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _parse("--out", tmp_path / "new", "--no-uncertainty", "--formats", "png,uncertainty")
    assert "--formats asks for the uncertainty that --no-uncertainty skips" in capsys.readouterr().err
    # the default formats list the uncertainty too: with --no-uncertainty it is left out, not refused
    assert _parse("--out", tmp_path / "new", "--no-uncertainty", "--formats", "png,npy")
    assert _parse("--out", tmp_path / "new", "--no-uncertainty")


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def test_a_killed_writers_staging_folder_is_removed_by_the_next_run(tmp_path, monkeypatch):
    out = tmp_path / "out"
    pid = _dead_pid()
    with monkeypatch.context() as patched:
        patched.setattr(os, "getpid", lambda: pid)
        killed = staged_directory(out / "frame")  # killed inside the block: nothing exits it
        stale = killed.__enter__()
    (stale / "depth.npy").write_bytes(bytes(1 << 20))
    with pytest.raises(KeyboardInterrupt), staged_directory(out / "other") as live:
        assert is_stale_staging(stale) and not is_stale_staging(live)
        assert remove_stale_staging(out) == [stale] and live.is_dir(), "a running writer's folder is kept"
        raise KeyboardInterrupt
    assert list(out.iterdir()) == []
    stale.mkdir()
    (stale / "depth.npy").write_bytes(bytes(1 << 20))
    assert _parse("--out", out) == list(OUTPUT_FORMATS), "a stale staging folder is no output"
    assert list(out.iterdir()) == []


def test_overwrite_replaces_an_earlier_output_whole_and_nothing_else(tmp_path):
    out = tmp_path / "out"
    frame, result = _frame_and_result()
    write_frame_outputs(out, frame, result)
    assert why_not_replaceable(out) is None
    files = write_frame_outputs(out, frame, result, formats=("npy",), replace=True)
    assert (
        {p.name for p in out.iterdir()}
        == {p.name for p in files}
        == {
            "depth.npy",
            "uncertainty.npy",
            "frame.json",
        }
    )
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="holds notes.txt, which its frame.json does not list"):
        write_frame_outputs(out, frame, result, formats=("png",), replace=True)
    assert {p.name for p in out.iterdir()} == {"depth.npy", "uncertainty.npy", "frame.json", "notes.txt"}
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "frame.json").write_text(json.dumps({"files": {}}))
    assert "holds no frame.json of transdiff-infer's" in why_not_replaceable(tmp_path / "photos")
    assert list(tmp_path.glob(".*")) == []


def test_overwrite_of_a_folder_that_is_no_output_is_refused_before_the_model_loads(
    small_frame_files, tmp_path, capsys
):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"\xff\xd8")
    run = ["--checkpoint", tmp_path / "never-loaded.ckpt", *small_frame_files, "--out", out, "--overwrite"]
    status, text = infer(capsys, *run)
    assert status == 2 and "never-loaded" not in text, text
    assert (
        f"--overwrite: {out} holds no frame.json of transdiff-infer's, so it is not an earlier output" in text
    )
    assert [p.name for p in out.iterdir()] == ["holiday.jpg"]


def test_help_and_usage_errors_load_none_of_the_models_libraries():
    """``transdiff-infer --help`` (and a usage error) answer before torch, Lightning, matplotlib... are imported."""
    heavy = ("torch", "lightning", "hydra", "matplotlib", "diffusers", "scipy", "cv2", "trimesh", "pybullet")
    probe = (
        "import sys\n"
        "from transdiff.cli.infer import main\n"
        "for argv in (['--help'], ['--rgb', 'x.png']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as exit:\n"
        "        assert exit.code == (0 if argv == ['--help'] else 2), exit.code\n"
        f"print(sorted(name for name in {heavy!r} if name in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "[]", f"imported by --help: {result.stdout.splitlines()[-1]}"


def test_the_pipeline_and_its_outputs_load_no_training_libraries():
    """A trained model runs in plain PyTorch: loading the pipeline, completing a frame and writing its files
    (every format, the panel too) import neither Lightning nor torchmetrics (two seconds of transdiff-infer's
    start-up) nor matplotlib (0.3 s; the panel is drawn with OpenCV) nor torch's compiler (diffusers' import of
    it, 1.2-2 s, is kept out by ``transdiff.models``); a training still gets a LightningModule
    of the same model (LightningTask), with the model's own state-dict keys."""
    probe = (
        "import sys, tempfile\n"
        "import numpy as np\n"
        "import transdiff.cli.infer, transdiff.inference.api, transdiff.inference.outputs\n"
        "from transdiff.inference.api import infer_frame\n"
        "from transdiff.inference.frames import RGBDFrame\n"
        "from transdiff.inference.outputs import write_frame_outputs\n"
        "from transdiff.pipeline import TransDiffPipeline\n"
        "pipeline = TransDiffPipeline.from_pretrained()\n"
        "rng = np.random.default_rng(0)\n"
        "K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])\n"
        "frame = RGBDFrame('probe', rng.random((48, 64, 3)), np.full((48, 64), 0.7, np.float32), K)\n"
        "out = infer_frame(pipeline, frame.rgb, frame.depth, frame.K, image_size=(48, 64))\n"
        "assert np.isfinite(out.depth).all()\n"
        "files = write_frame_outputs(tempfile.mkdtemp(), frame, out)\n"
        "assert {'panel.png', 'uncertainty.png'} <= {f.name for f in files}, files\n"
        "names = ('lightning', 'torchmetrics', 'pybullet', 'matplotlib', 'torch._dynamo')\n"
        "print(sorted(name for name in names if name in sys.modules))\n"
        "import pickle\n"
        "from transdiff.models.task import as_lightning\n"
        "task = as_lightning(pipeline.model)\n"
        "assert task.state_dict().keys() == pipeline.model.state_dict().keys()\n"
        "print(type(task).__mro__[1].__name__, pickle.loads(pickle.dumps(task)).model.stage)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    imported, task = result.stdout.splitlines()[-2:]
    assert imported == "[]", f"imported by a frame's completion: {imported}"
    assert task == "LightningModule transdiff"  # and it pickles, as DDP's spawned processes need


def test_a_run_without_grasps_loads_no_grasp_planner():
    """What a frame's completion and its files need leaves out the planner and PyBullet (a second of start-up):
    they load when --grasps asks for them."""
    probe = (
        "import sys\n"
        "import transdiff.cli.infer, transdiff.inference.api, transdiff.inference.outputs\n"
        "print(sorted(name for name in ('pybullet', 'transdiff.grasp.planner') if name in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "[]", (
        f"imported without --grasps: {result.stdout.splitlines()[-1]}"
    )
