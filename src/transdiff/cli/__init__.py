"""Command-line entry points. Hydra apps read the config tree in the repository's ``conf/``."""

from pathlib import Path

CONFIG_DIR = str(Path(__file__).resolve().parents[3] / "conf")
