"""The Hydra config tree of every entry point, shipped as package data so that they run from any folder."""

from pathlib import Path

#: the folder of the tree (a checkout's top-level ``conf/`` links to it)
CONFIG_DIR = str(Path(__file__).resolve().parent)
