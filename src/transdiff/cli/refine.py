"""``transdiff-refine``: cache the initially refined depth (priors + global optimization) of a dataset."""

import hydra
from omegaconf import DictConfig

from transdiff.cli import CONFIG_DIR


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="refine")
def main(cfg: DictConfig) -> dict:
    import logging

    from hydra.utils import instantiate

    from transdiff.models.checkpoint import build_model
    from transdiff.refine import build_cache

    model = build_model(cfg.model)
    datamodule = instantiate(cfg.data)
    # of the train split, only the frames a training reads (data.train_frames)
    datasets = [datamodule.training_frames() if s == "train" else datamodule.split(s) for s in cfg.splits]
    counts = build_cache(model, datasets, cfg.out_dir, cfg.batch_size, cfg.overwrite)
    logging.getLogger(__name__).info("refined-depth cache %s: %s", cfg.out_dir, counts)
    return counts


if __name__ == "__main__":
    main()
