"""``transdiff-train``: fit a method, test its best checkpoint, write metrics.json (Hydra app)."""

import hydra
from omegaconf import DictConfig

from transdiff.cli import CONFIG_DIR


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg: DictConfig) -> float | None:
    from transdiff.experiment import train

    return train(cfg)


if __name__ == "__main__":
    main()
