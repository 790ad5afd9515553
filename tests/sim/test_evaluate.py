import numpy as np
import pytest

from hrp_pipeline.sim.evaluate import ExpertAgent, evaluate, success_stats

pytestmark = pytest.mark.render


@pytest.mark.slow
@pytest.mark.parametrize("task", ["button-press-topdown-v3", "drawer-open-v3"])
def test_the_scripted_expert_scores_about_100_percent_through_the_harness(task):
    results = evaluate(task, ExpertAgent(task), episodes=3, seed=0, image_size=48, camera="top_cap2",
                       record_first=True)
    assert all(r.success for r in results)
    assert all(r.steps < 500 for r in results)
    assert len(results[0].frames) == results[0].steps + 1 and results[0].frames[0].shape == (48, 48, 3)
    assert len({r.seed for r in results}) == 3


def test_a_do_nothing_agent_fails_at_the_horizon():
    class Still:
        def reset(self, seed=None):
            pass

        def act(self, obs):
            return np.zeros(4, np.float32)

    (result,) = evaluate("drawer-open-v3", Still(), episodes=1, seed=0, image_size=32, camera="top_cap2")
    assert not result.success and result.steps == 500


def test_success_stats_by_hand():
    s = success_stats([True, False, True, True])
    assert s["mean"] == 0.75 and s["n"] == 4
    assert s["stderr"] == pytest.approx(np.std([1, 0, 1, 1], ddof=1) / 2)


def test_each_episode_seeds_the_agent_with_its_start_so_outcomes_do_not_depend_on_scheduling():
    import torch

    from hrp_pipeline.sim.evaluate import eval_starts

    class Random:
        """Acts like a sampling policy: draws from the generator its reset seeded."""

        def __init__(self):
            self.seeds, self.actions = [], []

        def reset(self, seed=None):
            self.seeds.append(seed)
            self.generator = torch.Generator().manual_seed(seed)

        def act(self, obs):
            action = (torch.rand(4, generator=self.generator) * 2 - 1).numpy()
            self.actions.append(action)
            return action

    runs = []
    for global_seed in (1, 2):  # whatever ran before in this process
        torch.manual_seed(global_seed)
        agent = Random()
        results = evaluate("drawer-open-v3", agent, episodes=2, seed=0, image_size=32, camera="top_cap2")
        runs.append((agent, results))
    (a, results_a), (b, results_b) = runs
    assert a.seeds == b.seeds == eval_starts(0, 2) == [r.seed for r in results_a]
    assert all(np.array_equal(x, y) for x, y in zip(a.actions, b.actions, strict=True))


def test_gap_closed_by_hand():
    """(row - proprio) / (pose - proprio) per cell; no gap to close: None; no ceiling row: untouched."""
    from hrp_pipeline.evaluation import add_gap_closed, format_table

    def cell(mean):
        return {"mean": mean, "stderr": 0.0, "n": 10}

    table = {"base": {"t": cell(0.5), "u": cell(0.3), "average": cell(0.4)},
             "proprio": {"t": cell(0.2), "u": cell(0.3), "average": cell(0.25)},
             "pose": {"t": cell(0.8), "u": cell(0.3), "average": cell(0.55)}}
    add_gap_closed(table)
    assert table["base"]["t"]["gap_closed"] == 0.5  # 0.3 of a 0.6 gap
    assert table["base"]["u"]["gap_closed"] is None  # pose no better than no image: nothing to close
    assert table["base"]["average"]["gap_closed"] == 0.5
    assert table["proprio"]["t"]["gap_closed"] == 0 and table["pose"]["t"]["gap_closed"] == 1
    text = format_table(table, ["t", "u"])
    assert "share of the gap closed" in text and "+0.50" in text
    assert add_gap_closed({"base": {"t": cell(0.5)}}) == {"base": {"t": cell(0.5)}}


def test_pooled_over_the_image_tasks_by_hand():
    from hrp_pipeline.evaluation import format_table, pooled_over

    def cell(mean, n=10):
        return {"mean": mean, "stderr": 0.0, "n": n}

    tasks = ["assembly-v3", "bin-picking-v3", "hammer-v3", "drawer-open-v3"]
    row = {"assembly-v3": cell(0.2), "bin-picking-v3": cell(0.3), "hammer-v3": cell(0.4), "drawer-open-v3": cell(1.0)}
    pooled = pooled_over(row, tasks[:3])
    assert pooled["n"] == 30 and pooled["mean"] == pytest.approx(0.3)
    # the standard error of 9 successes in 30 rollouts (sample std / sqrt(n))
    assert pooled["stderr"] == pytest.approx(np.std([1] * 9 + [0] * 21, ddof=1) / np.sqrt(30))
    rows = {"base": row, "proprio": {t: cell(0.1) for t in tasks}, "pose": {t: cell(0.6) for t in tasks}}
    text = format_table({name: {**r, "average": cell(0.5, 40)} for name, r in rows.items()}, tasks)
    assert "pooled over the tasks that need the image (assembly, bin-picking, hammer): base 0.30" in text
    assert "gap closed there: base +0.40" in text
