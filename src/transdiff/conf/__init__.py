"""The Hydra config tree of every entry point, shipped as package data so that they run from any folder, and the
resolver its configs use.

``${mixed_precision:<accelerator>}`` in a config is ``bf16-mixed`` where bfloat16 is fast (a GPU, or a CPU with
AVX512-BF16 or AMX) and ``32-true`` elsewhere: on a CPU without them bfloat16 autocast is emulated, and the demo's
TransDiff training ran 12 times slower per step under it (AMD EPYC with AVX2: 0.11 against 1.28 steps a second).
"""

from pathlib import Path

from omegaconf import OmegaConf

#: the folder of the tree (a checkout's top-level ``conf/`` links to it)
CONFIG_DIR = str(Path(__file__).resolve().parent)


def mixed_precision(accelerator: str) -> str:
    """Lightning's ``precision`` for mixed-precision training on ``accelerator`` on this machine."""
    import torch  # when a config is resolved, not when a command line only names the configs' folder

    if accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available()):
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return "bf16-mixed" if native else "32-true"
    return "bf16-mixed"


OmegaConf.register_new_resolver("mixed_precision", mixed_precision, replace=True)
