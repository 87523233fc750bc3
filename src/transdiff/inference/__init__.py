"""Inference on a user's RGB-D frames: read and check them, complete them with a TransDiff pipeline at its
working resolution, and write the results (``transdiff-infer`` is the command line over this package).

    from transdiff.inference import infer_frame, read_frame, read_intrinsics, write_frame_outputs
"""

from transdiff.inference.api import FrameResult, infer_frame
from transdiff.inference.frames import RGBDFrame, folder_frames, read_depth, read_folder_frame, read_frame
from transdiff.inference.grasping import fit_table_plane, grasp_records, plan_frame_grasps
from transdiff.inference.intrinsics import check_intrinsics, read_intrinsics, write_intrinsics
from transdiff.inference.outputs import OUTPUT_FORMATS, write_frame_outputs
from transdiff.pipeline import DEFAULT_IMAGE_SIZE

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "OUTPUT_FORMATS",
    "FrameResult",
    "RGBDFrame",
    "check_intrinsics",
    "fit_table_plane",
    "folder_frames",
    "grasp_records",
    "infer_frame",
    "plan_frame_grasps",
    "read_depth",
    "read_folder_frame",
    "read_frame",
    "read_intrinsics",
    "write_frame_outputs",
    "write_intrinsics",
]
