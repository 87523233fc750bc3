"""Command-line entry points. Hydra apps read the config tree shipped inside the package (:data:`CONFIG_DIR`), so
they run from any folder after ``pip install``.

``${mixed_precision:<accelerator>}`` in a config is ``bf16-mixed`` where bfloat16 is fast (a GPU, or a CPU with
AVX512-BF16 or AMX) and ``32-true`` elsewhere: on a CPU without them bfloat16 autocast is emulated, and the demo's
TransDiff training ran 12 times slower per step under it (AMD EPYC with AVX2: 0.11 against 1.28 steps a second).
"""

import torch
from omegaconf import OmegaConf

from transdiff.conf import CONFIG_DIR

__all__ = ["CONFIG_DIR", "mixed_precision"]


def mixed_precision(accelerator: str) -> str:
    """Lightning's ``precision`` for mixed-precision training on ``accelerator`` on this machine."""
    if accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available()):
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return "bf16-mixed" if native else "32-true"
    return "bf16-mixed"


OmegaConf.register_new_resolver("mixed_precision", mixed_precision, replace=True)
