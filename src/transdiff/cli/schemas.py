"""The dataclasses behind conf/'s YAML as Hydra schemas (Hydra's structured configs).

A config node that a schema types holds every field of its dataclass, with the dataclass's default (their one
owner) wherever the YAML does not set it; a key the dataclass lacks is an error when Hydra composes the config,
and ``transdiff-grasp --cfg job`` (or ``transdiff-generate --cfg job``) prints every field with its value.
The apps register them before Hydra composes; tests that compose these configs call :func:`register` too.
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore


def register() -> None:
    """Store the schemas that conf/'s defaults lists name: ``schema/grasp_benchmark`` (the ``benchmark`` node of
    conf/grasp.yaml) and ``generate_schema`` (the root of conf/generate.yaml)."""
    from transdiff.grasp.rollout import GraspBenchmarkConfig
    from transdiff.synth.generate import GenerateCommand

    store = ConfigStore.instance()
    store.store(group="schema", name="grasp_benchmark", node=GraspBenchmarkConfig)
    store.store(name="generate_schema", node=GenerateCommand)
