"""``transdiff-eval``: test a checkpoint or a baseline on the test split, write metrics.json (Hydra app)."""

import hydra
from omegaconf import DictConfig

from transdiff.cli import CONFIG_DIR


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg: DictConfig) -> dict:
    from transdiff.experiment import evaluate

    return evaluate(cfg)


if __name__ == "__main__":
    main()
