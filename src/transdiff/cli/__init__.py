"""Command-line entry points. Hydra apps read the config tree shipped inside the package (:data:`CONFIG_DIR`), so
they run from any folder after ``pip install``. Importing this package imports no torch: ``transdiff-infer
--help`` answers before the model's libraries load."""

from transdiff.conf import CONFIG_DIR, mixed_precision

__all__ = ["CONFIG_DIR", "mixed_precision"]
