"""The networks, their losses and their training task.

diffusers is imported here, before any model module uses it, without ``torch._dynamo``: diffusers imports the
compiler at its top only to mark its attention classes for ``torch.compile`` (with the identity as its fallback
when the import fails), and that import is 1.2-2 s of every command's start-up, ``transdiff-infer``'s most of
all. Nothing here compiles. Where the compiler is loaded already (Lightning loads it), this changes nothing, and
it stays importable afterwards for whoever needs it.
"""

import sys


def _import_diffusers_without_compiler() -> None:
    if "diffusers" in sys.modules or "torch._dynamo" in sys.modules:
        return
    import torch  # noqa: F401  (torch itself must import with its compiler reachable)

    sys.modules["torch._dynamo"] = None  # an import of it raises ImportError while this is in place
    try:
        import diffusers  # noqa: F401
    finally:
        del sys.modules["torch._dynamo"]


_import_diffusers_without_compiler()
