"""Clutter-removal metrics from attempt logs (pure functions).

An attempt log is a list of rows (dicts, one per grasp attempt, as written to ``attempts.csv``) holding at least
``round`` (a round is one scene cleared once), ``objects`` (how many objects the round started with),
``success`` (0/1), ``removed`` (objects lifted off the table by the attempt), ``attempt`` (its index in the round,
from 0) and ``plan_seconds``. A round in which no grasp was ever found has no attempt row; pass its object count
in ``empty_rounds`` so that it counts in the declutter rate.

- SR (success rate) = successes / attempts, pooled over all attempts (VGN's success rate).
- DR (declutter rate) = objects removed / objects, per round, then the mean over rounds (the paper's and VGN's
  "percent cleared"); ``dr_pooled`` = all objects removed / all objects.
- first-grasp success: the share of rounds whose first attempt succeeded.
- SR by the grasped glass's depth error (:func:`success_by_target_error`): attempts binned by the method's median
  |error| on the object the planner aimed at (``target_error``), so that a method's failures can be read against
  its per-glass accuracy.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np


def _rounds(rows: Sequence[Mapping]) -> dict[str, list[Mapping]]:
    rounds: dict[str, list[Mapping]] = {}
    for row in rows:
        rounds.setdefault(str(row["round"]), []).append(row)
    return rounds


def success_rate(rows: Sequence[Mapping]) -> float:
    """Successes / attempts (NaN without attempts)."""
    if not rows:
        return float("nan")
    return float(np.mean([int(row["success"]) for row in rows]))


def declutter_rates(rows: Sequence[Mapping], empty_rounds: Iterable[int] = ()) -> tuple[float, float]:
    """(mean over rounds of removed / objects, pooled removed / objects); NaN without rounds."""
    per_round, removed_total, objects_total = [], 0, 0
    for attempts in _rounds(rows).values():
        objects = int(attempts[0]["objects"])
        if any(int(a["objects"]) != objects for a in attempts):
            raise ValueError(f"round {attempts[0]['round']}: its rows disagree on the object count")
        removed = min(sum(int(a["removed"]) for a in attempts), objects)
        per_round.append(removed / objects)
        removed_total += removed
        objects_total += objects
    for objects in empty_rounds:
        per_round.append(0.0)
        objects_total += int(objects)
    if not per_round:
        return float("nan"), float("nan")
    return float(np.mean(per_round)), removed_total / objects_total


def first_grasp_success(rows: Sequence[Mapping], empty_rounds: Iterable[int] = ()) -> float:
    """Share of rounds whose first attempt succeeded (a round without attempts counts as a miss)."""
    firsts = [
        int(min(attempts, key=lambda a: int(a["attempt"]))["success"]) for attempts in _rounds(rows).values()
    ]
    firsts += [0 for _ in empty_rounds]
    return float(np.mean(firsts)) if firsts else float("nan")


#: bin edges (m) of the grasped glass's median depth error in :func:`success_by_target_error`
TARGET_ERROR_EDGES = (0.005, 0.01, 0.02, 0.05)


def success_by_target_error(
    rows: Sequence[Mapping], edges: Sequence[float] = TARGET_ERROR_EDGES
) -> list[dict[str, float]]:
    """Per bin of ``target_error`` (``[0, e0), [e0, e1), ..., [e_last, inf)``, metres): ``low``, ``high``
    (None for the last, open bin), ``attempts`` and ``sr`` (NaN for an empty bin). Rows without a target error
    (no known object aimed at, or a log written before the column existed) are left out."""
    errors, successes = [], []
    for row in rows:
        value = row.get("target_error", "")
        if value not in ("", None):
            errors.append(float(value))
            successes.append(int(row["success"]))
    errors, successes = np.asarray(errors), np.asarray(successes)
    bounds = [0.0, *edges, float("inf")]
    bins = []
    for low, high in zip(bounds[:-1], bounds[1:], strict=True):
        inside = (errors >= low) & (errors < high)
        bins.append(
            {
                "low": low,
                "high": None if np.isinf(high) else high,
                "attempts": float(inside.sum()),
                "sr": float(successes[inside].mean()) if inside.any() else float("nan"),
            }
        )
    return bins


def summarize(rows: Sequence[Mapping], empty_rounds: Sequence[int] = ()) -> dict[str, float]:
    """The benchmark's numbers: ``sr``, ``dr``, ``dr_pooled`` and ``first_grasp_sr`` (fractions in [0, 1]), the
    counts, and the mean planning time per attempt (seconds)."""
    dr, dr_pooled = declutter_rates(rows, empty_rounds)
    plan = [float(row["plan_seconds"]) for row in rows if "plan_seconds" in row]
    depth = [float(row["depth_seconds"]) for row in rows if "depth_seconds" in row]
    return {
        "sr": success_rate(rows),
        "dr": dr,
        "dr_pooled": dr_pooled,
        "first_grasp_sr": first_grasp_success(rows, empty_rounds),
        "attempts": float(len(rows)),
        "successes": float(sum(int(row["success"]) for row in rows)),
        "rounds": float(len(_rounds(rows)) + len(empty_rounds)),
        "objects": float(
            sum(int(a[0]["objects"]) for a in _rounds(rows).values()) + sum(int(n) for n in empty_rounds)
        ),
        "plan_seconds": float(np.mean(plan)) if plan else float("nan"),
        "depth_seconds": float(np.mean(depth)) if depth else float("nan"),
    }


def read_log(path: str | Path) -> list[dict]:
    """Rows of a run's ``attempts.csv`` or ``rounds.csv`` (numbers as numbers), for :func:`summarize`."""
    rows = []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            rows.append({k: _number(v) for k, v in row.items()})
    return rows


def _number(value: str):
    try:
        return int(value)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            return value
