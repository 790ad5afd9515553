"""The per-rollout rows evaluate writes are enough to recompute its tables exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hrp_pipeline.evaluation import (add_gap_closed, eval_table, paired_table, paired_tables, rows_from_episodes,
                                     tables_from_episodes)
from hrp_pipeline.rollouts import episode_rows


def _rows(seed=0):
    rng = np.random.default_rng(seed)
    tasks, rows = ["assembly-v3", "hammer-v3"], []
    for encoder in ["base", "hrp", "proprio", "pose", "random"]:
        for task in tasks:
            for policy_seed in (0, 1, 2):
                starts = [int(s) for s in rng.integers(0, 2**32, 6)] if encoder == "base" else None
                rows.append({"encoder": encoder, "task": task, "seed": policy_seed,
                             "successes": [bool(x) for x in rng.random(6) < 0.5],
                             "steps": [int(x) for x in rng.integers(50, 501, 6)], "seeds": starts, "frames": []})
    for r in rows:  # every policy of a (task, seed) from the same starts
        r["seeds"] = next(b["seeds"] for b in rows if b["encoder"] == "base" and b["task"] == r["task"]
                          and b["seed"] == r["seed"])
    return rows, tasks


def test_rows_round_trip_and_the_tables_are_the_same_bytes():
    rows, tasks = _rows()
    episodes = json.loads(json.dumps(episode_rows(rows)))  # as read back from the file
    assert len(episodes) == 5 * 2 * 3 * 6 and episodes[0]["task"] == "assembly"
    back = rows_from_episodes(episodes)
    assert [{k: r[k] for k in ("encoder", "task", "seed", "successes", "steps", "seeds")} for r in rows] == back
    table, paired = tables_from_episodes(episodes)
    names = ["base", "hrp", "proprio", "pose", "random"]
    assert json.dumps(table) == json.dumps(add_gap_closed(eval_table(rows, names, tasks)))
    assert json.dumps(paired) == json.dumps(paired_tables(rows, tasks))
    assert set(paired) == {"hrp-base", "base-proprio", "base-random", "hrp-proprio"}


def test_comparisons_asked_for_are_added_and_an_unknown_row_is_named():
    rows, tasks = _rows(1)
    episodes = json.loads(json.dumps(episode_rows(rows)))
    _, paired = tables_from_episodes(episodes, (("random", "proprio"), ("hrp", "base")))
    assert list(paired) == ["hrp-base", "base-proprio", "base-random", "hrp-proprio", "random-proprio"]
    assert paired["random-proprio"] == paired_table(rows, tasks, "random", "proprio")["random-proprio"]
    assert paired["random-proprio"]["average"]["n"] == 2 * 3 * 6
    with pytest.raises(ValueError, match="no rows of mae1000 .the rows hold base, hrp, pose, proprio, random"):
        tables_from_episodes(episodes, (("mae1000", "random"),))
