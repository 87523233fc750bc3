"""The weights the platform ships, as package data, and where an entry point looks when it is given none.

The standard library only: a command line names these in its help before it imports torch.
"""

import os
from pathlib import Path

#: the shipped weights folder (a checkout's ``weights/cpu`` links to it)
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "cpu"
#: the environment variable that points every entry point at another default weights folder
WEIGHTS_ENV = "TRANSDIFF_WEIGHTS"


def default_weights() -> Path:
    """The weights folder used when none is named: ``$TRANSDIFF_WEIGHTS`` where set, else the shipped one."""
    return Path(os.environ.get(WEIGHTS_ENV) or SHIPPED_WEIGHTS)
