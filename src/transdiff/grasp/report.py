"""The grasp table (the paper's table VI) from the ``metrics.json`` of ``transdiff-grasp`` runs.

    python -m transdiff.grasp.report outputs/grasp/multiruns/<stamp> [outputs/grasp/runs/<stamp> ...]
    python -m transdiff.grasp.report --pool <run over scenes 0-59> <run over scenes 60-119> ...

prints it and writes ``<first directory>/grasp_table.md``; a Hydra multirun of ``transdiff-grasp`` writes it into
its sweep directory by itself when its jobs are done (:class:`GraspTableCallback`).

``--pool`` reads the 120-scene benchmark split over processes or machines (``scenes=[...]`` per run): runs of one
method with the same settings (the benchmark's, and the Hydra run's ``sources`` and ``checkpoints``) become one
row, their SR and DR computed anew from the attempt logs, as one run over all their scenes would have.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import yaml

from transdiff.grasp import metrics
from transdiff.grasp.sources import METHODS
from transdiff.io import write_atomic

#: the paper's table VI (real robot, 120 scenes of 1-5 of 8 glass objects): SR, DR in percent
PAPER = {"transdiff": (87.5, 86.70), "rftrans": (75.83, 69.24), "cleargrasp": (55.83, 49.72)}
COLUMNS = (
    ("sr", "SR (%)", 100),
    ("dr", "DR (%)", 100),
    ("dr_pooled", "DR pooled (%)", 100),
    ("first_grasp_sr", "first grasp (%)", 100),
    ("attempts", "attempts", 1),
    ("rounds", "rounds", 1),
    ("plan_seconds", "plan (s)", 1),
    ("depth_seconds", "depth (s)", 1),
    ("seconds", "wall (s)", 1),
)


def grasp_runs(dirs: list[Path]) -> list[tuple[str, Path, dict]]:
    """(method, run directory, payload) of every grasp run's ``metrics.json`` under ``dirs``."""
    runs = []
    for root in dirs:
        root = Path(root)
        files = [root] if root.is_file() else sorted(root.rglob("metrics.json"))
        for file in files:
            try:
                payload = json.loads(file.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            if payload.get("task") == "grasp" and "grasp" in payload:
                runs.append((payload.get("method", "?"), file.parent, payload))
    order = {m: i for i, m in enumerate(METHODS)}
    return sorted(runs, key=lambda r: (order.get(r[0], len(order)), str(r[1])))


#: benchmark config keys that say where and how fast a run ran, not what it measured
MACHINE_KEYS = ("cache_dir", "threads")


def _run_settings(run_dir: Path, payload: dict) -> str:
    """What makes two runs of one method the same experiment: the benchmark config (``scenes`` aside, which is
    what a split varies, and the machine's :data:`MACHINE_KEYS`) and, for a Hydra run, its ``sources`` and
    ``checkpoints`` (the depth model)."""
    config = {k: v for k, v in payload.get("config", {}).items() if k not in MACHINE_KEYS}
    settings = {"benchmark": config}
    hydra_config = run_dir / ".hydra" / "config.yaml"
    if hydra_config.is_file():
        config = yaml.safe_load(hydra_config.read_text()) or {}
        settings |= {key: config.get(key) for key in ("sources", "checkpoints")}
    return json.dumps(settings, sort_keys=True, default=str)


def _log(path: Path) -> list[dict]:
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: pooling recomputes the rates from each run's attempt logs"
        )
    return metrics.read_log(path)


def pool_runs(runs: list[tuple[str, Path, dict]]) -> list[tuple[str, Path, dict]]:
    """``runs`` with each group of one method and the same settings merged into one payload whose ``grasp`` and
    ``by_target_error`` are recomputed from the group's ``attempts.csv`` and ``rounds.csv``. The runs of a group
    must cover different scenes (a scene in two runs would count twice)."""
    groups: dict[tuple[str, str], list[tuple[Path, dict]]] = {}
    for method, run_dir, payload in runs:
        groups.setdefault((method, _run_settings(run_dir, payload)), []).append((run_dir, payload))
    pooled = []
    for (method, _), members in groups.items():
        if len(members) == 1:
            pooled.append((method, members[0][0], members[0][1]))
            continue
        rows, rounds, seen = [], [], {}
        for run_dir, _ in members:
            for scene_round in _log(run_dir / "rounds.csv"):
                scene = scene_round["scene"]
                if scene in seen:
                    raise ValueError(
                        f"scene {scene} is in two runs of {method} with the same settings ({seen[scene]} and "
                        f"{run_dir}): pool runs over disjoint scenes"
                    )
                seen[scene] = run_dir
                rounds.append(scene_round)
            rows += _log(run_dir / "attempts.csv")
        empty = [r["objects"] for r in rounds if r["attempts"] == 0]
        summary = metrics.summarize(rows, empty)
        summary["seconds"] = sum(p["grasp"].get("seconds", float("nan")) for _, p in members)
        payload = {
            "task": "grasp",
            "method": method,
            "grasp": summary,
            "by_target_error": metrics.success_by_target_error(rows),
            "pooled": [str(run_dir) for run_dir, _ in members],
        }
        pooled.append((method, members[0][0], payload))
    return pooled


def _cell(value, scale: float) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if scale == 100:
        return f"{100 * value:.1f}"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.2f}"


def _bin_label(low: float, high: float | None) -> str:
    if high is None:
        return f">= {100 * low:g} cm"
    return f"< {100 * high:g} cm" if low == 0 else f"{100 * low:g}-{100 * high:g} cm"


def grasp_table(dirs: list[Path], pool: bool = False) -> str:
    """The grasp table, then SR against the grasped glass's depth error for the runs that logged it; ``pool``:
    runs of one experiment over different scenes as one row (:func:`pool_runs`)."""
    runs = grasp_runs(dirs)
    if not runs:
        raise FileNotFoundError(f"no grasp metrics.json under {', '.join(str(d) for d in dirs)}")
    if pool:
        runs = pool_runs(runs)
    names = [m for m, _, _ in runs]
    named = [
        (method if names.count(method) == 1 else f"{method} ({run_dir.name})", payload)
        for method, run_dir, payload in runs
    ]
    lines = [
        "| method | " + " | ".join(header for _, header, _ in COLUMNS) + " |",
        "|---|" + "---:|" * len(COLUMNS),
    ]
    for label, payload in named:
        summary = payload["grasp"]
        lines.append(f"| {label} | " + " | ".join(_cell(summary.get(k), s) for k, _, s in COLUMNS) + " |")
    paper = ", ".join(f"{m} {sr} / {dr}" for m, (sr, dr) in PAPER.items())
    lines += ["", f"Paper (table VI, real robot) SR / DR: {paper}."]
    pooled = [f"{label}: {', '.join(p['pooled'])}" for label, p in named if p.get("pooled")]
    if pooled:
        lines += ["", "Pooled over runs: " + "; ".join(pooled) + "."]
    binned = [(label, p["by_target_error"]) for label, p in named if p.get("by_target_error")]
    if binned:
        headers = [_bin_label(b["low"], b["high"]) for b in binned[0][1]]  # the bins each run stored
        lines += [
            "",
            "SR (%) by the method's median depth error on the grasped glass (attempts in brackets):",
            "",
            "| method | " + " | ".join(headers) + " |",
            "|---|" + "---:|" * len(headers),
        ]
        for label, bins in binned:
            cells = ["-" if not b["attempts"] else f"{100 * b['sr']:.0f} ({b['attempts']:.0f})" for b in bins]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


try:
    from hydra.experimental.callback import Callback
except ImportError:  # pragma: no cover - hydra is a dependency
    Callback = object


class GraspTableCallback(Callback):
    """Hydra callback: at the end of a multirun, ``<sweep dir>/grasp_table.md`` from its jobs' metrics."""

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep = Path(config.hydra.sweep.dir)
        try:
            table = grasp_table([sweep])
        except FileNotFoundError:
            return
        write_atomic(sweep / "grasp_table.md", lambda tmp: tmp.write_text(table))
        print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m transdiff.grasp.report", description=__doc__.split("\n")[0]
    )
    parser.add_argument("dirs", nargs="+", type=Path, help="grasp run or multirun directories")
    parser.add_argument(
        "--pool", action="store_true", help="one row per method and settings over the runs' scenes together"
    )
    args = parser.parse_args(argv)
    dirs = args.dirs
    try:
        table = grasp_table(dirs, pool=args.pool)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    write_atomic(
        dirs[0] / "grasp_table.md" if dirs[0].is_dir() else dirs[0].parent / "grasp_table.md",
        lambda tmp: tmp.write_text(table),
    )
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
