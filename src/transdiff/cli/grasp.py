"""``transdiff-grasp``: grasp evaluation in PyBullet with one depth method (Hydra app).

    transdiff-grasp method=ground_truth num_scenes=20
    transdiff-grasp -m method=raw,ground_truth,cleargrasp,transdiff checkpoints.priors=<ckpt> \\
        sources.transdiff.checkpoint=<ckpt>          # every method; the sweep dir gets grasp_table.md
"""

import hydra
from omegaconf import DictConfig

from transdiff.cli import CONFIG_DIR
from transdiff.cli.schemas import register

register()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="grasp")
def main(cfg: DictConfig) -> float:
    from transdiff.grasp.benchmark import run_from_config

    return run_from_config(cfg)["sr"]


if __name__ == "__main__":
    main()
