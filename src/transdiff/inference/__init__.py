"""Inference on a user's RGB-D frames: read and check them, complete them with a TransDiff pipeline at its
working resolution, and write the results (``transdiff-infer`` is the command line over this package).

    from transdiff.inference import infer_frame, read_frame, read_intrinsics, write_frame_outputs

The names load on first use (PEP 562): a light module of the package (:mod:`transdiff.inference.folders`) does not
import the model's libraries with it.
"""

from importlib import import_module

#: every public name, by the module that owns it
_OWNERS = {
    "FrameResult": "api",
    "infer_frame": "api",
    "RGBDFrame": "frames",
    "folder_frames": "frames",
    "read_depth": "frames",
    "read_folder_frame": "frames",
    "read_frame": "frames",
    "fit_table_plane": "grasping",
    "grasp_records": "grasping",
    "plan_frame_grasps": "grasping",
    "check_intrinsics": "intrinsics",
    "read_intrinsics": "intrinsics",
    "write_intrinsics": "intrinsics",
    "OUTPUT_FORMATS": "folders",
    "write_frame_outputs": "outputs",
}
__all__ = sorted(_OWNERS)


def __getattr__(name: str):
    if name not in _OWNERS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_OWNERS[name]}"), name)
