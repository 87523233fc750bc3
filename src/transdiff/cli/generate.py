"""``transdiff-generate``: synthetic transparent-object RGB-D data (Hydra app; profiles smoke, cpu, paper)."""

import hydra
from omegaconf import DictConfig

from transdiff.cli import CONFIG_DIR
from transdiff.cli.schemas import register

register()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="generate")
def main(cfg: DictConfig) -> None:
    from transdiff.synth.generate import generate_from_config

    generate_from_config(cfg)


if __name__ == "__main__":
    main()
