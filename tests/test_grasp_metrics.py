"""Success and declutter rates against attempt logs computed by hand."""

from __future__ import annotations

import math

import pytest

from transdiff.grasp.metrics import (
    declutter_rates,
    first_grasp_success,
    success_by_target_error,
    success_rate,
    summarize,
)


def _row(round_, attempt, objects, success, removed=None, plan=0.5):
    removed = success if removed is None else removed
    return {
        "round": round_,
        "attempt": attempt,
        "objects": objects,
        "success": success,
        "removed": removed,
        "plan_seconds": plan,
    }


# round a: 3 objects, S F S S -> cleared (3/3); round b: 2 objects, F F -> 0/2 (two failures end it);
# round c: 4 objects, S then no grasp -> 1/4; round d: 1 object, no grasp at all (no rows) -> 0/1
LOG = [
    _row("a", 0, 3, 1),
    _row("a", 1, 3, 0),
    _row("a", 2, 3, 1),
    _row("a", 3, 3, 1, plan=1.5),
    _row("b", 0, 2, 0),
    _row("b", 1, 2, 0),
    _row("c", 0, 4, 1),
]


def test_success_rate_is_successes_over_attempts():
    assert success_rate(LOG) == pytest.approx(4 / 7)
    assert math.isnan(success_rate([]))


def test_declutter_rate_per_round_and_pooled():
    dr, pooled = declutter_rates(LOG)
    assert dr == pytest.approx((3 / 3 + 0 / 2 + 1 / 4) / 3)
    assert pooled == pytest.approx(4 / 9)
    dr, pooled = declutter_rates(LOG, empty_rounds=[1])
    assert dr == pytest.approx((1 + 0 + 0.25 + 0) / 4)
    assert pooled == pytest.approx(4 / 10)


def test_first_grasp_success():
    assert first_grasp_success(LOG) == pytest.approx(2 / 3)  # a and c
    assert first_grasp_success(list(reversed(LOG)), empty_rounds=[1]) == pytest.approx(2 / 4)


def test_summary():
    summary = summarize(LOG, empty_rounds=[1])
    assert summary["sr"] == pytest.approx(4 / 7)
    assert summary["attempts"] == 7 and summary["successes"] == 4
    assert summary["rounds"] == 4 and summary["objects"] == 10
    assert summary["plan_seconds"] == pytest.approx((6 * 0.5 + 1.5) / 7)


def test_one_grasp_lifting_two_objects_counts_both_but_never_more_than_the_round_had():
    log = [_row("x", 0, 2, 1, removed=2), _row("y", 0, 1, 1, removed=2)]
    assert declutter_rates(log) == (1.0, 1.0)


def test_rows_of_a_round_must_agree_on_its_object_count():
    with pytest.raises(ValueError, match="object count"):
        declutter_rates([_row("a", 0, 3, 1), _row("a", 1, 2, 0)])


def test_success_by_the_grasped_glass_error():
    # errors 2 mm (S), 4 mm (F), 7 mm (S), 3 cm (F), 8 cm (F), and one attempt on no known object
    log = [
        _row("a", i, 5, success) | {"target_error": error}
        for i, (success, error) in enumerate(
            [(1, 0.002), (0, 0.004), (1, 0.007), (0, 0.03), (0, 0.08), (1, "")]
        )
    ]
    bins = success_by_target_error(log)
    assert [(b["low"], b["high"]) for b in bins] == [
        (0.0, 0.005),
        (0.005, 0.01),
        (0.01, 0.02),
        (0.02, 0.05),
        (0.05, None),
    ]
    assert [b["attempts"] for b in bins] == [2, 1, 0, 1, 1]
    assert [b["sr"] for b in bins[:2]] == [0.5, 1.0] and math.isnan(bins[2]["sr"])
    assert bins[3]["sr"] == bins[4]["sr"] == 0.0
    assert [b["attempts"] for b in success_by_target_error(log, edges=[0.01])] == [3, 2]


def test_the_methods_table_reads_every_grasp_run(tmp_path):
    import json

    from transdiff.grasp.report import grasp_table

    for name, sr in (("transdiff", 0.9), ("raw", 0.1), ("ground_truth", 1.0)):
        run = tmp_path / name
        run.mkdir()
        summary = {"sr": sr, "dr": sr / 2, "dr_pooled": sr / 2, "first_grasp_sr": sr, "attempts": 10.0}
        (run / "metrics.json").write_text(json.dumps({"task": "grasp", "method": name, "grasp": summary}))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "metrics.json").write_text(json.dumps({"test": {}}))  # a training run: not a row
    table = grasp_table([tmp_path])
    rows = [line for line in table.splitlines() if line.startswith("| ") and "method" not in line]
    assert [row.split("|")[1].strip() for row in rows] == ["raw", "ground_truth", "transdiff"]
    assert "| transdiff | 90.0 | 45.0 |" in table
    assert "grasped glass" not in table  # no run logged its target errors
    # a run that did: its SR per error bin, with the attempts
    payload = json.loads((tmp_path / "transdiff" / "metrics.json").read_text())
    payload["by_target_error"] = success_by_target_error(
        [_row("a", 0, 2, 1) | {"target_error": 0.003}, _row("a", 1, 2, 0) | {"target_error": 0.06}]
    )
    (tmp_path / "transdiff" / "metrics.json").write_text(json.dumps(payload))
    table = grasp_table([tmp_path])
    assert "| method | < 0.5 cm | 0.5-1 cm | 1-2 cm | 2-5 cm | >= 5 cm |" in table
    assert "| transdiff | 100 (1) | - | - | - | 0 (1) |" in table
    with pytest.raises(FileNotFoundError):
        grasp_table([tmp_path / "other"])


def _grasp_run(folder, scenes: dict[int, list[int]], priors: str = "weights/cpu", cache: str = "data/.cache"):
    """A transdiff-grasp run directory over ``scenes`` (scene -> the successes of its attempts, [] = no grasp)."""
    import csv
    import json

    from transdiff.grasp.metrics import summarize

    folder.mkdir(parents=True)
    (folder / ".hydra").mkdir()
    (folder / ".hydra" / "config.yaml").write_text(f"sources: {{}}\ncheckpoints:\n  priors: {priors}\n")
    rows, rounds = [], []
    for scene, successes in scenes.items():
        name = f"scene{scene:04d}"
        rows += [
            _row(name, i, 2, s) | {"target_error": 0.003 if s else 0.06} for i, s in enumerate(successes)
        ]
        rounds.append({"round": name, "scene": scene, "objects": 2, "attempts": len(successes)})
    for file, table in (("attempts.csv", rows), ("rounds.csv", rounds)):
        with open(folder / file, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(table)
    empty = [r["objects"] for r in rounds if r["attempts"] == 0]
    payload = {"task": "grasp", "method": "transdiff", "grasp": summarize(rows, empty) | {"seconds": 10.0}}
    config = {"num_scenes": 120, "cache_dir": cache}
    (folder / "metrics.json").write_text(json.dumps(payload | {"config": config}))


def test_pooled_runs_are_one_row_computed_from_their_attempts(tmp_path):
    from transdiff.grasp.report import grasp_table, main

    # run a: scene 0 S S (2/2 cleared), scene 1 F F (0/2); run b: scene 2 S F S (2/2), scene 3 no grasp (0/2)
    _grasp_run(tmp_path / "a", {0: [1, 1], 1: [0, 0]})
    _grasp_run(tmp_path / "b", {2: [1, 0, 1], 3: []}, cache="/elsewhere/.cache")  # another machine
    _grasp_run(tmp_path / "other-priors", {0: [1, 1]}, priors="weights/candidates/priors-462.ckpt")
    separate = grasp_table([tmp_path / "a", tmp_path / "b"])
    assert "| transdiff (a) | 50.0 | 50.0 |" in separate and "| transdiff (b) | 66.7 | 50.0 |" in separate
    table = grasp_table([tmp_path], pool=True)
    # 7 attempts, 4 successes; DR per round (1 + 0 + 1 + 0) / 4; first grasps 2 of 4 rounds
    assert "| transdiff (a) | 57.1 | 50.0 | 50.0 | 50.0 | 7 | 4 |" in table
    assert "| transdiff (other-priors) | 100.0 | 100.0 |" in table  # other checkpoints: not pooled
    assert f"{tmp_path / 'a'}, {tmp_path / 'b'}" in table
    assert "| transdiff (a) | 100 (4) | - | - | - | 0 (3) |" in table
    # the same scene twice would count twice
    _grasp_run(tmp_path / "again", {1: [1]})
    with pytest.raises(ValueError, match="scene 1 is in two runs"):
        grasp_table([tmp_path], pool=True)
    assert main(["--pool", str(tmp_path)]) == 1
