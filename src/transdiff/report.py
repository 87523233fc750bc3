"""Markdown tables from the ``metrics.json`` files of runs: the demo's report, sweep summaries, benchmarks.

:func:`paper_tables` lays the runs under some directories out as the TransDiff paper does, each table on the
test split's transparent pixels, over all test images and per dataset subset, followed by the per-glass table and,
for runs with an uncertainty, its AUSE; the methods tables add every pixel with ground truth:

- methods (tables I, II), one per dataset: a row per method (:func:`method_name`), baselines first; of the
  TransDiff runs only those at the headline setting (standard training, :func:`headline_steps` inference steps),
  or every one, named by its setting, where a dataset has none at it;
- inference steps (table III), one per dataset: the TransDiff runs with a ``training_mode`` and refined
  conditioning. The headline (standard training, ``t=`` its steps), then the standard runs evaluated with fewer
  steps, then the runs trained for their ``target_steps``, each section with the most steps first;
- conditioning (table IV): the TransDiff runs at the headline setting by ``conditioning``, a section per dataset.

A row's name that two runs of one table share gets each run's directory (relative to their common folder).

:func:`timing_table`, :func:`targets_table` and :func:`bound_table` lay out
:class:`~transdiff.profiling.Measurement` s of ``make bench``, :func:`operations_table` its operation profile.
"""

from __future__ import annotations

import functools
import json
import os
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from transdiff.configs import upgrade_model_config
from transdiff.metrics.depth import METRIC_NAMES
from transdiff.profiling import STAGES, Measurement, OperationProfile, TimingTargets

HEADERS = {
    "rmse": "RMSE",
    "rel": "REL",
    "mae": "MAE",
    "delta1.05": "δ1.05",
    "delta1.10": "δ1.10",
    "delta1.25": "δ1.25",
}
#: The column order of the paper's ablation tables (III, IV).
ABLATION_COLUMNS = ("rel", "rmse", "mae", "delta1.05", "delta1.10", "delta1.25")
METHOD_NAMES = {
    "transdiff.models.raw.RawDepth": "raw",
    "transdiff.models.regression.DepthRegression": "regression",
    "transdiff.models.cleargrasp.ClearGraspBaseline": "cleargrasp",
    "transdiff.models.transdiff.TransDiff": "transdiff",
}
#: Rows of the methods table in this order (the paper's: sensor, baselines, TransDiff); other names follow.
METHOD_ORDER = ("raw", "cleargrasp", "cleargrasp_oracle", "regression", "transdiff_only_rgb", "transdiff")
CONDITIONING_ORDER = ("refined", "only_rgb")
#: The model config TransDiff runs are built from: its defaults are the headline setting.
TRANSDIFF_CONFIG = Path(__file__).with_name("conf") / "model" / "transdiff.yaml"
CHANGED_INFERENCE = "Directly change inference without training"
TRAINED_STEPS = "Train with different inference steps"

#: Rows of a table: ``(name, metrics.json)``, or ``(section title, None)`` for a section row.
Rows = Iterable[tuple[str, dict | None]]


def read_metrics(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.json (did the run finish?)")
    return json.loads(path.read_text())


def metrics_table(
    runs: Mapping[str, dict | None] | Rows,
    stage: str = "test",
    region: str = "transparent",
    subset: str | None = None,
    columns: Sequence[str] = METRIC_NAMES,
    label: str = "method",
) -> str:
    """One row per method: RMSE, REL, MAE (metres, 3 decimals) and the deltas (percent, 2 decimals), in
    ``columns`` order, overall or on one dataset subset. A run of ``None`` is a section row: its name in italics."""
    header = f"| {label} | " + " | ".join(HEADERS[m] for m in columns) + " | images |"
    lines = [header, "|" + "---|" * (len(columns) + 2)]
    for name, metrics in runs.items() if isinstance(runs, Mapping) else runs:
        if metrics is None:
            lines.append(f"| *{name}* |" + " |" * (len(columns) + 1))
            continue
        results = metrics[stage][region]
        overall = results["overall"] if subset is None else results["per_subset"][subset]
        cells = [f"{overall[m]:.3f}" if m in ("rmse", "rel", "mae") else f"{overall[m]:.2f}" for m in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {overall['num_images']} |")
    return "\n".join(lines) + "\n"


def _section_table(
    header: str, runs: Mapping[str, dict | None] | Rows, section: str, subset: str | None, cells: Callable
) -> str:
    """A table of one ``metrics.json`` section, overall or on one subset: a row per run that has it, its cells
    ``cells(results)``; a run of ``None`` is a section row."""
    columns = header.count("|") - 2
    lines = [header, "|---|" + "---:|" * columns]
    for name, metrics in runs.items() if isinstance(runs, Mapping) else runs:
        if metrics is None:
            lines.append(f"| *{name}* |" + " |" * columns)
            continue
        results = metrics.get(section)
        if results and (subset is None or subset in results["per_subset"]):
            row = results["overall"] if subset is None else results["per_subset"][subset]
            lines.append(f"| {name} | " + " | ".join(cells(row)) + " |")
    return "\n".join(lines) + "\n"


def glass_table(
    runs: Mapping[str, dict | None] | Rows,
    stage: str = "test",
    subset: str | None = None,
    label: str = "method",
) -> str:
    """One row per method: the median over glasses of each glass's median |error| (cm) and the share of glasses
    within 1, 2, 5 cm and worse than 5 cm (:mod:`transdiff.metrics.glass`); runs without per-glass metrics are
    left out, a run of ``None`` is a section row."""
    header = (
        f"| {label} | median glass error (cm) | ≤ 1 cm (%) | ≤ 2 cm (%) | ≤ 5 cm (%) | > 5 cm (%) | glasses |"
    )
    shares = ("under_1cm", "under_2cm", "under_5cm", "over_5cm")
    return _section_table(
        header,
        runs,
        f"{stage}_glass",
        subset,
        lambda row: [
            f"{100 * row['median_error']:.2f}",
            *(f"{row[k]:.0f}" for k in shares),
            str(int(row["num_glasses"])),
        ],
    )


def uncertainty_table(
    runs: Mapping[str, dict | None] | Rows,
    stage: str = "test",
    subset: str | None = None,
    label: str = "method",
) -> str:
    """One row per method that reports an uncertainty: the AUSE of RMSE on the transparent pixels (the area
    between the RMSE as pixels are dropped by that uncertainty and by the error itself), that of a random
    ranking, and their ratio (1: no better than chance)."""
    header = f"| {label} | AUSE (m) | random ranking (m) | AUSE / random | images |"
    return _section_table(
        header,
        runs,
        f"{stage}_uncertainty",
        subset,
        lambda row: [
            f"{row['ause_rmse']:.4f}",
            f"{row['ause_rmse_random']:.4f}",
            f"{row['ause_ratio']:.3f}",
            str(int(row["num_images"])),
        ],
    )


@dataclass(frozen=True)
class Run:
    """One run directory's ``metrics.json``."""

    directory: Path
    metrics: dict

    @property
    def config(self) -> dict:
        """The evaluated model config; a metrics.json of before it was recorded has the class only."""
        return upgrade_model_config(
            self.metrics.get("model_config") or {"_target_": self.metrics.get("model")}
        )

    @property
    def dataset(self) -> str:
        return Path(self.metrics.get("data_root") or "unknown dataset").name

    @property
    def subsets(self) -> list[str]:
        return list(self.metrics["test"]["transparent"]["per_subset"])


def _natural_key(path: Path) -> list[tuple[int, int, str]]:
    """Hydra's job folders 0, 1, ..., 10 in numeric order."""
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in path.parts]


def find_runs(directories: Sequence[str | Path]) -> list[Run]:
    """Every run with test metrics at or below ``directories`` (a run dir, or a Hydra multirun dir of job
    folders), each once, in path order."""
    found: dict[Path, Path] = {}
    for directory in map(Path, directories):
        if not directory.is_dir():
            raise FileNotFoundError(f"{directory}: not a directory")
        paths = list(directory.rglob("metrics.json"))
        if not paths:
            raise FileNotFoundError(
                f"{directory}: no metrics.json in it or below it; pass run or multirun directories of finished runs"
            )
        found |= {path.parent.resolve(): path.parent for path in paths}
    runs = [Run(found[key], read_metrics(found[key])) for key in sorted(found, key=_natural_key)]
    tested = [run for run in runs if run.metrics.get("test", {}).get("transparent")]
    if not tested:
        raise ValueError(
            f"none of the {len(runs)} metrics.json files under {', '.join(map(str, directories))} has test "
            "metrics (were they trained with test=false?)"
        )
    return tested


def method_name(config: Mapping) -> str:
    """The paper's name of the method a model config builds; the class name for a class it does not know."""
    target = str(config.get("_target_"))
    name = METHOD_NAMES.get(target, target.rsplit(".", 1)[-1])
    if name == "cleargrasp" and config.get("oracle"):
        return "cleargrasp_oracle"
    if name == "transdiff" and config.get("conditioning") == "only_rgb":
        return "transdiff_only_rgb"
    return name


def _order(name: str, known: Sequence[str]) -> tuple[int, str]:
    return (known.index(name), "") if name in known else (len(known), name)


def _is_transdiff(run: Run) -> bool:
    return METHOD_NAMES.get(run.config.get("_target_")) == "transdiff"


@functools.cache
def headline_steps() -> int:
    """DDIM steps TransDiff trains and reports its headline numbers with (table III's first row): those a run
    takes unless told otherwise, its model config's."""
    return int(OmegaConf.load(TRANSDIFF_CONFIG).num_inference_steps)


def _is_headline(run: Run) -> bool:
    """TransDiff as its headline numbers are measured; a config without the ablation keys is taken to be."""
    config = run.config
    return (
        config.get("training_mode", "standard") == "standard"
        and config.get("num_inference_steps", headline_steps()) == headline_steps()
    )


#: A table's rows, by section: ``(section title or None, [(row name, run), ...])``.
Sections = list[tuple[str | None, list[tuple[str, Run]]]]


def _unique(rows: list[tuple[str, Run]]) -> list[tuple[str, dict]]:
    """Rows with their metrics; a name that several rows share gets each row's run directory (resolved: the
    folders a user typed may mix absolute and relative paths)."""
    folders: dict[str, list[Path]] = {}
    for name, run in rows:
        folders.setdefault(name, []).append(run.directory.resolve())
    return [
        (
            f"{name} ({os.path.relpath(run.directory.resolve(), os.path.commonpath(folders[name]))})"
            if len(folders[name]) > 1
            else name,
            run.metrics,
        )
        for name, run in rows
    ]


def _table(
    title: str, sections: Sections, columns: Sequence[str], label: str, all_pixels: bool = False
) -> str:
    """``## title``, then the table over all test images and one per subset that any of its runs has (of the
    runs that have it), on the transparent pixels (and, with ``all_pixels``, on every pixel with ground truth
    too); a section without rows is left out."""

    def rows(subset: str | None) -> list[tuple[str, dict | None]]:
        table: list[tuple[str, dict | None]] = []
        for section, entries in sections:
            kept = [(name, run) for name, run in entries if subset is None or subset in run.subsets]
            if kept:
                table += ([(section, None)] if section else []) + _unique(kept)
        return table

    subsets = sorted({s for _, entries in sections for _, run in entries for s in run.subsets})
    parts = [f"## {title}\n"]
    for subset in (None, *subsets):
        parts += [
            f"### {subset or 'all test images'}, transparent pixels\n",
            metrics_table(rows(subset), subset=subset, columns=columns, label=label),
        ]
        if all_pixels:
            parts += [
                f"### {subset or 'all test images'}, every pixel with ground truth\n",
                metrics_table(rows(subset), region="all", subset=subset, columns=columns, label=label),
            ]
        for key, what, table in (
            ("test_glass", "per glass object", glass_table),
            ("test_uncertainty", "the uncertainty's ranking of the errors", uncertainty_table),
        ):
            if any(run.metrics.get(key) for _, entries in sections for _, run in entries):
                parts += [
                    f"{subset or 'All test images'}, {what}:\n",
                    table(rows(subset), subset=subset, label=label),
                ]
    return "\n".join(parts)


def _by_dataset(runs: Iterable[Run]) -> dict[str, list[Run]]:
    grouped: dict[str, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.dataset, []).append(run)
    return dict(sorted(grouped.items()))


def pipeline_label(settings: Mapping) -> str:
    """How a TransDiff pipeline ran (``metrics.json``'s ``pipeline``), in a table row's words."""
    chains = settings.get("num_samples") or 1
    words = [f"{settings['num_inference_steps']} steps" + (f" x {chains} chains" if chains > 1 else "")]
    if settings.get("eta"):
        words.append(f"eta {settings['eta']:g}")
    if settings.get("keep_raw_outside_mask"):
        margin = settings.get("keep_raw_margin_px")
        words.append("sensor depth off the glass" + (f" beyond {margin} px" if margin else ""))
    if settings.get("glass_median_px"):
        words.append(f"{settings['glass_median_px']} px glass median")
    if settings.get("precision", "32") != "32":
        words.append(settings["precision"])
    return ", ".join(words)


def _methods_row(run: Run, headline: bool) -> tuple[str, Run]:
    """A methods table's row: the method's name, with its training and sampling setting when not the headline,
    and the pipeline settings a TransDiff evaluation ran with."""
    name, config = method_name(run.config), run.config
    if not _is_transdiff(run):
        return name, run
    settings = run.metrics.get("pipeline")
    if headline:
        return (f"{name} ({pipeline_label(settings)})" if settings else name), run
    trained = f"K = {config['target_steps']}" if config.get("training_mode") == "target_steps" else "standard"
    sampled = (
        pipeline_label(settings)
        if settings
        else f"{config.get('num_inference_steps', headline_steps())} steps"
    )
    return f"{name} ({trained}, {sampled})", run


def methods_tables(runs: Sequence[Run]) -> list[str]:
    """Paper tables I, II: one per dataset, a row per method; TransDiff at its headline setting, or, where a
    dataset has no run at it (the shipped K = 2 model), every TransDiff run, named by its setting."""
    tables = []
    for dataset, members in _by_dataset(runs).items():
        headline = any(_is_transdiff(r) and _is_headline(r) for r in members)
        kept = [r for r in members if not headline or not _is_transdiff(r) or _is_headline(r)]
        kept.sort(key=lambda r: _order(method_name(r.config), METHOD_ORDER))
        rows = [_methods_row(r, headline) for r in kept]
        tables.append(
            _table(
                f"Methods (paper tables I, II): {dataset}",
                [(None, rows)],
                METRIC_NAMES,
                "method",
                all_pixels=True,
            )
        )
    return tables


def _steps_sections(runs: Sequence[Run]) -> Sections:
    """Table III's sections: the headline steps, fewer steps at inference only, fewer steps in training too."""

    def rows(key: str, mode: str, headline: bool | None = None) -> list[tuple[str, Run]]:
        members = [
            r for r in runs
            if r.config["training_mode"] == mode and key in r.config
            and (headline is None or (r.config[key] == headline_steps()) == headline)
        ]  # fmt: skip
        return [(f"t={r.config[key]}", r) for r in sorted(members, key=lambda r: -r.config[key])]

    return [
        (None, rows("num_inference_steps", "standard", headline=True)),
        (CHANGED_INFERENCE, rows("num_inference_steps", "standard", headline=False)),
        (TRAINED_STEPS, rows("target_steps", "target_steps")),
    ]


def steps_tables(runs: Sequence[Run]) -> list[str]:
    """Paper table III: one per dataset, TransDiff (refined conditioning) by its number of inference steps."""
    candidates = [
        r for r in runs
        if _is_transdiff(r) and "training_mode" in r.config and r.config.get("conditioning", "refined") == "refined"
    ]  # fmt: skip
    tables = []
    for dataset, members in _by_dataset(candidates).items():
        sections = _steps_sections(members)
        if any(rows for _, rows in sections):
            title = f"Inference steps (paper table III): {dataset}"
            tables.append(_table(title, sections, ABLATION_COLUMNS, "inference steps"))
    return tables


def conditioning_tables(runs: Sequence[Run]) -> list[str]:
    """Paper table IV: TransDiff at the headline setting by its conditioning, a section per dataset."""
    candidates = [r for r in runs if _is_transdiff(r) and "conditioning" in r.config and _is_headline(r)]
    sections: Sections = []
    for dataset, members in _by_dataset(candidates).items():
        rows = [(r.config["conditioning"], r) for r in members]
        rows.sort(key=lambda row: _order(row[0], CONDITIONING_ORDER))
        sections.append((dataset, rows))
    return (
        [_table("Conditioning (paper table IV)", sections, ABLATION_COLUMNS, "conditioning")]
        if sections
        else []
    )


def paper_tables(directories: Sequence[str | Path]) -> str:
    """The Markdown document of every table that the runs under ``directories`` fill (see the module doc)."""
    runs = find_runs(directories)
    heading = (
        f"# Test metrics of {len(runs)} runs under {', '.join(f'`{d}`' for d in directories)}\n\n"
        "Metres for RMSE/REL/MAE, percent for δ.\n"
    )
    return "\n".join([heading, *methods_tables(runs), *steps_tables(runs), *conditioning_tables(runs)])


# --- timings (make bench) ---------------------------------------------------------------------------------


def size_label(size: tuple[int, int]) -> str:
    return f"{size[1]}x{size[0]}"


def timing_table(measurements: list[Measurement]) -> str:
    """Seconds per stage (the step column: the median DDIM step) and peak memory, a row per configuration."""
    gpu = "gpu" in measurements[0].memory_mb
    header = ["size", "steps", "chains", *STAGES, "denoiser step", "model", "frame", "peak RSS (MB)"]
    header += ["peak GPU (MB)"] if gpu else []
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for m in measurements:
        cells = [size_label(m.size), str(m.num_inference_steps), str(m.num_samples)]
        cells += [f"{m.seconds[s]:.3f}" if s in m.seconds else "-" for s in STAGES]
        cells += [f"{statistics.median(m.step_seconds):.3f}", f"{m.seconds['total']:.3f}"]
        cells += [f"{m.seconds['frame']:.3f}", f"{m.memory_mb['rss']:.0f}"]
        cells += [f"{m.memory_mb['gpu']:.0f}"] if gpu else []
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def targets_table(
    measurements: Sequence[Measurement], real: Sequence[Measurement], targets: TimingTargets
) -> str:
    """Each target against what was measured: the seconds of a whole frame in the target's configuration (on a
    test render, or on the real fixture frame: ``real``), and the peak memory of every configuration at the
    targets' memory size."""
    lines = ["| target | whose | measured | limit | result |", "|---|---|---|---|---|"]
    for target in targets.frames:
        chains = target.num_samples
        name = (
            f"{'the real frame' if target.real else 'a frame'} at {size_label(target.size)}, "
            f"{target.num_inference_steps} steps, {chains} chain{'s' * (chains > 1)}"
        )
        found = [m for m in (real if target.real else measurements) if target.matches(m)]
        limit = f"{target.seconds:.1f} s"
        if not found:
            lines.append(f"| {name} | {target.source} | not measured | {limit} | - |")
            continue
        seconds = found[0].seconds["frame"]
        result = "pass" if seconds <= target.seconds else "FAIL"
        lines.append(f"| {name} | {target.source} | {seconds:.3f} s | {limit} | {result} |")
    at_size = [m for m in [*measurements, *real] if m.size == targets.memory_size]
    memory = f"peak RSS at {size_label(targets.memory_size)} (every configuration)"
    if at_size:
        peak = max(m.memory_mb["rss"] for m in at_size)
        result = "pass" if peak <= targets.memory_mb else "FAIL"
        lines.append(f"| {memory} | | {peak:.0f} MB | {targets.memory_mb:.0f} MB | {result} |")
    else:
        lines.append(f"| {memory} | | not measured | {targets.memory_mb:.0f} MB | - |")
    return "\n".join(lines) + "\n"


def bound_table(measurement: Measurement, peak_gflops: float) -> str:
    """Where one configuration's time goes against what this CPU can do: per stage its operations, seconds,
    throughput and share of the dense peak ``peak_gflops``, and the stage's time at that peak (the global
    optimization's sparse solve counts no operations: its measured time stands)."""
    lines = [
        "| stage | GFLOP | seconds | GFLOP/s | of the peak | seconds at the peak |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    floor = 0.0
    for name in STAGES:
        if name not in measurement.seconds:
            continue
        seconds, gflop = measurement.seconds[name], measurement.gflop.get(name, 0.0)
        if gflop > 0:
            at_peak = gflop / peak_gflops
            rate = gflop / seconds
            cells = [
                f"{gflop:.2f}",
                f"{seconds:.3f}",
                f"{rate:.0f}",
                f"{rate / peak_gflops:.0%}",
                f"{at_peak:.3f}",
            ]
        else:
            at_peak = seconds
            cells = ["-", f"{seconds:.3f}", "-", "-", f"{seconds:.3f} (as measured)"]
        floor += at_peak
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append(
        f"| the model | {measurement.gflop.get('total', 0.0):.2f} | {measurement.seconds['total']:.3f} | | | "
        f"{floor:.3f} |"
    )
    return "\n".join(lines) + "\n"


def operations_table(profile: OperationProfile, count: int = 12) -> str:
    """The ``count`` costliest operations of a frame by their own time, and what the frame spent outside
    torch's operations."""
    lines = ["| operation | calls | seconds | of the frame |", "|---|---:|---:|---:|"]
    for name, calls, seconds in profile.operations[:count]:
        lines.append(f"| `{name}` | {calls} | {seconds:.3f} | {seconds / profile.seconds:.0%} |")
    outside = profile.seconds - sum(seconds for _, _, seconds in profile.operations)
    lines.append(
        f"| outside torch's operations (the sparse solve, Python) | | {max(outside, 0.0):.3f} | "
        f"{max(outside, 0.0) / profile.seconds:.0%} |"
    )
    return "\n".join(lines) + "\n"
