"""``make cpu``: every stage of a profile (data, training, caches, evaluations, bench) as one resumable run.

A plan is one YAML file (``conf/stages/<plan>.yaml``): an output folder and its stages, each a platform command
with its Hydra overrides. A stage runs in ``<out_dir>/<stage>/`` (Hydra's run dir, or sweep dir with
``multirun``) and is done when its ``stage.json`` is there, written only after the command succeeded, so a
rerun skips what is done. A training stage interrupted mid-way continues from its ``last.ckpt``; the generator
and the refined-depth cache continue by themselves. ``{priors.best}`` in an override is the best checkpoint of
stage ``priors`` and ``{refine.dir}`` its folder; a stage waits for the stages it names and for ``after``.
Stages run side by side while their ``cores`` fit the machine, each with that many torch threads, and the run
ends with ``<out_dir>/REPORT.md``: the plan, each stage's wall time, and the bench report.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from transdiff.conf import CONFIG_DIR
from transdiff.io import write_atomic
from transdiff.report import glass_table, metrics_table, read_metrics

#: the folder of the plans, beside the other Hydra configs
PLANS_DIR = Path(CONFIG_DIR) / "stages"
#: the checkout a plan runs in (its bench script, its commit): make's PROJECT_ROOT, else the working folder
PROJECT_ROOT = Path(os.environ.get("PROJECT_ROOT") or Path.cwd())
DONE_FILE = "stage.json"
LOG_FILE = "stage.log"
REFERENCE = re.compile(r"\{([A-Za-z0-9_-]+)\.(best|dir)\}")
#: what each command is, to the runner: a module of transdiff.cli, or a script of the repository
COMMANDS = {
    "generate": "transdiff.cli.generate",
    "train": "transdiff.cli.train",
    "eval": "transdiff.cli.evaluate",
    "refine": "transdiff.cli.refine",
    "grasp": "transdiff.cli.grasp",
    "bench": "benchmarks/bench_pipeline.py",
}


class PlanError(ValueError):
    """A plan that cannot run: an unknown command or stage, a reference circle, a missing checkpoint."""


@dataclass
class Stage:
    name: str
    command: str
    args: list[str]
    after: list[str] = field(default_factory=list)
    cores: int = 1
    multirun: bool = False
    #: run only when named with ``--with`` (the hour-long grasp table)
    optional: bool = False
    #: a path (relative to the checkout) the stage reads and the project does not make, e.g. the fixture frames
    #: beside the checkout: without it the stage is left out, and the plan says so
    requires: str | None = None

    @property
    def needs(self) -> set[str]:
        named = {m.group(1) for arg in self.args for m in REFERENCE.finditer(arg)}
        return (set(self.after) | named) - {self.name}


@dataclass
class Plan:
    name: str
    out_dir: Path
    stages: dict[str, Stage]
    cores: int
    #: overrides added to every ``train`` stage (a GPU trainer, more epochs)
    train_args: list[str]
    #: stages left out because what they ``require`` is missing, with the path
    missing: dict[str, str] = field(default_factory=dict)

    def folder(self, stage: str) -> Path:
        return self.out_dir / stage

    def is_done(self, stage: str) -> bool:
        return (self.folder(stage) / DONE_FILE).is_file()

    def record(self, stage: str) -> dict:
        """What a done stage's ``stage.json`` says: command, wall time, when it finished."""
        return json.loads((self.folder(stage) / DONE_FILE).read_text())


def _flat(args: list) -> list[str]:
    """A YAML alias inside a list (``[*common, more]``) nests, and an alias of such a list nests again: flattened."""
    return [str(a) for arg in args for a in (_flat(arg) if isinstance(arg, list) else [arg])]


def load_plan(name_or_path: str, overrides: list[str] = (), include: list[str] = ()) -> Plan:
    """The plan ``conf/stages/<name>.yaml`` (or a path) with dotted overrides (``stages.priors.cores=2``);
    its optional stages only when ``include`` names them (``after`` one that is left out is dropped)."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PLANS_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in PLANS_DIR.glob("*.yaml")))
        raise PlanError(f"{path}: no such plan; the plans are {known}")
    cfg = OmegaConf.merge(OmegaConf.load(path), OmegaConf.from_dotlist(list(overrides)))
    cfg = OmegaConf.to_container(cfg, resolve=True)
    stages, left_out, missing = {}, set(), {}
    for name, node in (cfg.get("stages") or {}).items():
        if node is None:
            continue  # a stage taken out by an override (stages.bench=null)
        unknown = set(node) - {"command", "args", "after", "cores", "multirun", "optional", "requires"}
        if unknown:
            raise PlanError(f"{path}: stage {name}: unknown keys {sorted(unknown)}")
        if node.get("command") not in COMMANDS:
            raise PlanError(f"{path}: stage {name}: command must be one of {sorted(COMMANDS)}")
        args = _flat(node.pop("args", []))
        stage = Stage(name=name, args=args, **node)
        if stage.requires is not None and not (PROJECT_ROOT / stage.requires).exists():
            missing[name] = stage.requires
            left_out.add(name)
        elif not stage.optional or name in include:
            stages[name] = stage
        else:
            left_out.add(name)
    # a stage waits for an optional one only when it runs (the bench after the grasps)
    for stage in stages.values():
        stage.after = [name for name in stage.after if name not in left_out]
    plan = Plan(
        name=path.stem,
        out_dir=Path(cfg["out_dir"]).resolve(),
        stages=stages,
        cores=int(cfg.get("cores") or os.cpu_count() or 1),
        train_args=list(cfg.get("train_args") or []),
        missing=missing,
    )
    unknown = set(include) - set(stages)
    if unknown:
        raise PlanError(f"{path}: --with names stages that the plan lacks: {sorted(unknown)}")
    for stage in stages.values():
        unknown_needs = stage.needs - set(stages)
        if unknown_needs:
            raise PlanError(f"{path}: stage {stage.name} names unknown stages {sorted(unknown_needs)}")
    order(plan)  # fails on a circle
    return plan


def order(plan: Plan) -> list[str]:
    """The stages in an order that puts every stage after those it needs (the plan's order where free)."""
    done: list[str] = []
    pending = list(plan.stages)
    while pending:
        ready = [s for s in pending if plan.stages[s].needs <= set(done)]
        if not ready:
            raise PlanError(f"plan {plan.name}: stages {pending} need each other")
        done.append(ready[0])
        pending.remove(ready[0])
    return done


def best_checkpoint(folder: Path) -> Path:
    """The run's best checkpoint (``metrics.json``), or its ``last.ckpt`` when it never validated."""
    best = read_metrics(folder).get("best_checkpoint")
    path = Path(best) if best else folder / "checkpoints" / "last.ckpt"
    if not path.is_file():
        raise PlanError(f"{folder}: has no checkpoint ({path} is missing)")
    return path


def command_line(plan: Plan, stage: Stage) -> list[str]:
    """The command that runs ``stage``: references resolved, its folder set, ``resume=true`` where a training
    stage left a ``last.ckpt``."""

    def resolve(match: re.Match) -> str:
        folder = plan.folder(match.group(1))
        return str(best_checkpoint(folder) if match.group(2) == "best" else folder)

    args = [REFERENCE.sub(resolve, arg) for arg in stage.args]
    folder = plan.folder(stage.name)
    if stage.command == "bench":
        return [sys.executable, str(PROJECT_ROOT / COMMANDS["bench"]), *args, "--out", str(folder)]
    if stage.command == "train":
        args += plan.train_args
        if (folder / "checkpoints" / "last.ckpt").is_file():
            args.append("resume=true")
    where = [f"hydra.sweep.dir={folder}", "-m"] if stage.multirun else [f"hydra.run.dir={folder}"]
    return [sys.executable, "-m", COMMANDS[stage.command], *args, *where]


def _elapsed(seconds: float) -> str:
    return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"


@dataclass
class _Running:
    stage: Stage
    process: subprocess.Popen
    started: float
    log: object
    #: the commit of the code the stage runs
    commit: str


def _commit() -> str:
    """The repository's commit (short), with ``+`` when the work tree differs from it; ``unknown`` outside git."""

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=PROJECT_ROOT).stdout

    commit = git("rev-parse", "--short", "HEAD").strip()
    return (commit + "+" * bool(git("status", "--porcelain", "--untracked-files=no").strip())) or "unknown"


def _start(plan: Plan, stage: Stage) -> _Running:
    folder = plan.folder(stage.name)
    command = command_line(plan, stage)
    if stage.command == "bench" and folder.exists():
        shutil.rmtree(folder)  # an interrupted bench (no stage.json): it writes its folder whole or refuses
    folder.parent.mkdir(parents=True, exist_ok=True)
    log_path = plan.out_dir / f"{stage.name}.{LOG_FILE}"
    log = open(log_path, "a")  # noqa: SIM115 - closed when the process ends
    log.write(f"\n+ {' '.join(command)}\n")
    log.flush()
    threads = str(stage.cores)
    env = os.environ | {"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=PROJECT_ROOT)
    print(
        f"[{time.strftime('%H:%M:%S')}] start {stage.name} ({stage.cores} cores): log {log_path}", flush=True
    )
    return _Running(stage, process, time.monotonic(), log, _commit())


def _finish(plan: Plan, running: _Running, code: int) -> float:
    running.log.close()
    wall = time.monotonic() - running.started
    stage = running.stage
    if code == 0:
        record = {
            "stage": stage.name,
            "command": " ".join(running.process.args),
            "wall_s": round(wall, 1),
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
            "commit": running.commit,
        }
        folder = plan.folder(stage.name)
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / DONE_FILE, lambda tmp: tmp.write_text(json.dumps(record, indent=1) + "\n"))
    state = "done" if code == 0 else f"FAILED (exit {code})"
    print(f"[{time.strftime('%H:%M:%S')}] {state} {stage.name} in {_elapsed(wall)}", flush=True)
    return wall


def print_plan(plan: Plan) -> None:
    print(f"plan {plan.name}: {len(plan.stages)} stages in {plan.out_dir}, {plan.cores} cores")
    for name in order(plan):
        stage = plan.stages[name]
        state = "done, skipped" if plan.is_done(name) else "to run"
        needs = f" after {', '.join(sorted(stage.needs))}" if stage.needs else ""
        print(f"  {name:<26} {stage.command:<8} {stage.cores} cores{needs}: {state}")
    for name, path in plan.missing.items():
        print(f"  {name:<26} left out: it reads {PROJECT_ROOT / path}, which is not there")


def run_plan(plan: Plan, poll_s: float = 1.0) -> Path:
    """Run every stage not done yet, side by side where the cores allow; then write ``REPORT.md``."""
    print_plan(plan)
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    pending = [s for s in order(plan) if not plan.is_done(s)]
    running: dict[str, _Running] = {}
    failed: list[str] = []
    started = time.monotonic()
    while pending or running:
        free = plan.cores - sum(r.stage.cores for r in running.values())
        if not failed:
            for name in list(pending):
                stage = plan.stages[name]
                ready = all(plan.is_done(n) for n in stage.needs)
                if ready and (stage.cores <= free or not running):
                    running[name] = _start(plan, stage)
                    pending.remove(name)
                    free -= stage.cores
        elif not running:
            break
        time.sleep(poll_s)
        for name, job in list(running.items()):
            code = job.process.poll()
            if code is not None:
                _finish(plan, job, code)
                del running[name]
                if code:
                    failed.append(name)
    if failed:
        logs = ", ".join(str(plan.out_dir / f"{n}.{LOG_FILE}") for n in failed)
        raise SystemExit(f"stages {failed} failed: see {logs}; rerun to continue from where they stopped")
    print(f"all {len(plan.stages)} stages done ({_elapsed(time.monotonic() - started)} this time)")
    return write_report(plan)


def stage_times(plan: Plan) -> str:
    rows = ["| stage | command | wall time | finished | commit |", "|---|---|---:|---|---|"]
    total = 0.0
    for name in order(plan):
        record = plan.record(name)
        total += record["wall_s"]
        rows.append(
            f"| {name} | {plan.stages[name].command} | {_elapsed(record['wall_s'])} | {record['finished']} "
            f"| {record.get('commit', '-')} |"
        )
    rows.append(f"| sum | | {_elapsed(total)} | | |")
    return "\n".join(rows) + "\n"


def write_report(plan: Plan) -> Path:
    """``REPORT.md``: the commit, the stage times and every stage's command, then the grasp table and the bench
    report."""
    sections = [
        f"# Profile `{plan.name}`\n",
        f"- written at commit `{_commit()}`, {time.strftime('%Y-%m-%d %H:%M:%S')}, {plan.cores} cores; each stage's "
        "commit is in its row",
        f"- stages in `{plan.out_dir}`; rerun `make {plan.name}` to redo only what is missing",
        *[f"- stage `{name}` left out: `{path}` is not there" for name, path in plan.missing.items()],
        "",
        "## Stages\n",
        stage_times(plan),
        "Commands:\n",
        *[f"- `{name}`: `{plan.record(name)['command']}`" for name in order(plan)],
        "",
    ]
    outside = {name: read_metrics(plan.folder(name)) for name in order(plan) if plan.stages[name].requires}
    if outside:
        sections.append(
            "## Frames the project did not make\n\nStages that read data from outside (their `requires`), "
            "transparent pixels:\n\n"
            + metrics_table(outside, label="stage")
            + "\n"
            + glass_table(outside, label="stage")
        )
    for name in order(plan):
        if plan.stages[name].command == "grasp":
            sections.append(f"## Grasping (`{name}`)\n\n{(plan.folder(name) / 'grasp_table.md').read_text()}")
        if plan.stages[name].command == "bench":
            bench = (plan.folder(name) / "REPORT.md").read_text()
            bench = re.sub(r"\]\((?!http)([^)]+\.png)\)", rf"]({name}/\1)", bench)
            sections.append(re.sub(r"^#", "##", bench, flags=re.M))
    path = plan.out_dir / "REPORT.md"
    write_atomic(path, lambda tmp: tmp.write_text("\n".join(sections)))
    print(f"wrote {path}")
    return path


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan", help="a plan of conf/stages (cpu, results, toy) or a YAML path")
    parser.add_argument("overrides", nargs="*", help="dotted overrides, e.g. 'train_args=[trainer=gpu]'")
    parser.add_argument("--with", dest="include", nargs="*", default=[], help="optional stages to run too")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    args = parser.parse_args(argv)
    try:
        plan = load_plan(args.plan, args.overrides, args.include)
        if args.dry_run:
            print_plan(plan)
            return plan.out_dir / "REPORT.md"
        return run_plan(plan)
    except PlanError as error:
        raise SystemExit(f"error: {error}") from error


if __name__ == "__main__":
    main()
