"""Every config composes and instantiates what it names."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from conftest import REPO
from transdiff.cli import CONFIG_DIR

CONF = Path(CONFIG_DIR)
SWEEPS = REPO / "sweeps"
GROUPS = ("data", "model", "trainer", "callbacks", "logger", "experiment", "debug")


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(config_name: str, overrides: list[str], config_dir: Path = CONF):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
    # what Hydra fills in at run time
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = "/tmp/transdiff-compose"
        cfg.hydra.runtime.cwd = str(REPO)
        cfg.hydra.job.num = 0
        cfg.hydra.job.name = "compose"
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


CASES = [(app, group, option) for app in ("train", "eval") for group in GROUPS for option in _options(group)]


@pytest.mark.parametrize(("app", "group", "option"), CASES, ids=[f"{a}-{g}={o}" for a, g, o in CASES])
def test_every_config_composes(app, group, option):
    cfg = _compose(app, [f"{group}={option}"])
    resolved = OmegaConf.to_container(cfg, resolve=True)
    assert resolved["paths"]["output_dir"] == "/tmp/transdiff-compose"
    assert cfg.data._target_ == "transdiff.data.datamodule.DepthDataModule"


@pytest.mark.parametrize("option", _options("model"))
def test_models_instantiate(option):
    from transdiff.models.checkpoint import build_model

    cfg = _compose("train", [f"model={option}"])
    model = build_model(cfg.model)
    assert model.model_config["_target_"] == cfg.model._target_


@pytest.mark.parametrize("option", _options("callbacks"))
def test_callbacks_instantiate(option):
    from transdiff.experiment import build_callbacks

    callbacks = build_callbacks(_compose("train", [f"callbacks={option}"]))
    assert any(type(c).__name__ == "DepthMetricsLogger" for c in callbacks)


@pytest.mark.parametrize("option", ["cpu", "ddp_cpu"])
def test_cpu_trainers_instantiate(option):
    trainer = instantiate(_compose("train", [f"trainer={option}", "logger=none"]).trainer, logger=False)
    assert trainer.num_devices == (2 if option == "ddp_cpu" else 1)


LAUNCHERS = {
    "basic": "BasicLauncher",
    "joblib": "JoblibLauncher",
    "submitit_slurm": "SlurmLauncher",
    "local": "JoblibLauncher",
    "slurm": "SlurmLauncher",
}


@pytest.mark.parametrize("launcher", sorted(LAUNCHERS))
def test_launchers_compose(launcher):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(LAUNCHERS[launcher])
    if launcher == "slurm":
        assert cfg.hydra.launcher.timeout_min == 240 and cfg.hydra.launcher.max_num_timeout == 3


@pytest.mark.parametrize("sweep", sorted(p.stem for p in SWEEPS.glob("*.yaml")))
def test_sweeps_compose(sweep):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(SWEEPS), version_base="1.3"):
        cfg = compose(sweep, overrides=[f"hydra.searchpath=[file://{CONF}]"], return_hydra_config=True)
    assert cfg.hydra.mode.name == "MULTIRUN"
    assert cfg.hydra.sweeper.params
    assert cfg.data._target_ and cfg.model._target_


@pytest.mark.parametrize("profile", _options("profile"))
def test_generator_profiles_compose_into_the_generator_config(profile):
    from transdiff.synth.generate import GeneratorConfig, config_from_hydra, plan

    cfg = _compose("generate", [f"profile={profile}"])
    config = config_from_hydra(cfg)
    assert isinstance(config, GeneratorConfig) and config.profile == profile
    assert config.out_dir.endswith(f"synthetic-{profile}")
    assert isinstance(config.sensor.hole_fraction, tuple)
    assert len(plan(config)) == config.num_scenes


@pytest.mark.parametrize(
    ("app", "override", "message"),
    [
        (
            "generate",
            "+scene.max_glases=3",
            r"generate.scene: unknown key\(s\) \['max_glases'\]; valid keys: .*max_glasses",
        ),
        ("generate", "+spp_=8", r"generate: unknown key\(s\) \['spp_'\]"),
        ("grasp", "+benchmark.gripper.frction=1", r"benchmark.gripper: unknown key\(s\) \['frction'\]"),
    ],
)
def test_a_settings_typo_stops_the_generator_and_the_grasp_benchmark(app, override, message):
    from transdiff.grasp.benchmark import benchmark_config
    from transdiff.synth.generate import config_from_hydra

    cfg = _compose(app, [override])
    with pytest.raises(ValueError, match=message):
        config_from_hydra(cfg) if app == "generate" else benchmark_config(cfg.benchmark)


@pytest.mark.parametrize("model", ["cleargrasp", "cleargrasp_oracle"])
def test_refine_config_composes(model):
    cfg = _compose("refine", [f"model={model}"])
    assert cfg.model.oracle == (model == "cleargrasp_oracle")
    assert OmegaConf.to_container(cfg, resolve=True)["out_dir"].endswith("/refined")


@pytest.mark.parametrize(
    ("app", "override"), [("generate", "scene.max_glases=3"), ("grasp", "benchmark.planner.num_seed=3")]
)
def test_a_key_the_schema_lacks_is_refused_when_the_config_composes(app, override):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match=f"Could not override '{override.split('=')[0]}'"):
        _compose(app, [override])


def _leaves(node, prefix=""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.parametrize(("app", "node"), [("grasp", "benchmark"), ("generate", None)])
def test_the_yaml_states_no_default_of_its_schema_again(app, node):
    """Every field comes from the dataclass (the composed node has all of them); a value the YAML sets is one
    that differs from the dataclass's default, or is an interpolation."""
    import dataclasses

    from transdiff.grasp.rollout import GraspBenchmarkConfig
    from transdiff.synth.generate import GenerateCommand

    schema = GraspBenchmarkConfig if app == "grasp" else GenerateCommand
    composed = _compose(app, [])
    composed = composed[node] if node else composed
    assert {f.name for f in dataclasses.fields(schema)} <= set(composed)
    defaults = OmegaConf.to_container(OmegaConf.structured(schema))
    written = OmegaConf.to_container(OmegaConf.load(CONF / f"{app}.yaml"))
    written = written[node] if node else {k: v for k, v in written.items() if k != "defaults"}
    restated = []
    for key, value in _leaves(written):
        default = defaults
        for part in key.split("."):
            default = default[part]
        if not (isinstance(value, str) and "${" in value) and value == default:
            restated.append(key)
    assert not restated, f"{app}.yaml restates the defaults of {', '.join(restated)}"


@pytest.mark.parametrize("experiment", ["transdiff", "autoencoder"])
def test_mixed_precision_is_bfloat16_only_where_it_is_fast(experiment, monkeypatch):
    import torch

    import transdiff.cli as cli

    GlobalHydra.instance().clear()
    for native, expected in ((False, "32-true"), (True, "bf16-mixed")):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda native=native: native)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cpu = compose("train", overrides=[f"experiment={experiment}"])
            gpu = compose("train", overrides=[f"experiment={experiment}", "trainer=gpu"])
        GlobalHydra.instance().clear()
        assert cpu.trainer.precision == expected  # emulated bfloat16 on a CPU ran 12x slower
        assert gpu.trainer.precision == "bf16-mixed"
    assert cli.mixed_precision("gpu") == "bf16-mixed"


def test_a_stored_refiner_gains_the_settings_added_since_at_their_earlier_value():
    """A model config stored before ``delete_threshold`` existed ran at 0.5: it reads back so, wherever the
    refiner sits (a ClearGrasp model or TransDiff's refiner), may then be overridden, and a stored value stays."""
    from transdiff.configs import upgrade_model_config
    from transdiff.models.checkpoint import _merge_overrides

    refiner = {"_target_": "transdiff.models.cleargrasp.ClearGraspBaseline", "mask_dilation_px": 2}
    old = {"_target_": "transdiff.models.transdiff.TransDiff", "num_inference_steps": 2, "refiner": refiner}
    upgraded = upgrade_model_config(old)
    assert upgraded["refiner"] == refiner | {"delete_threshold": 0.5}
    assert "delete_threshold" not in upgraded
    assert upgrade_model_config(refiner)["delete_threshold"] == 0.5
    assert upgrade_model_config(refiner | {"delete_threshold": 0.2})["delete_threshold"] == 0.2
    merged = _merge_overrides(OmegaConf.create(upgraded), {"refiner": {"delete_threshold": 0.2}}, "old.ckpt")
    assert merged.refiner.delete_threshold == 0.2
