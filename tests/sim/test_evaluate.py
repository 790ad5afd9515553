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
        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(4, np.float32)

    (result,) = evaluate("drawer-open-v3", Still(), episodes=1, seed=0, image_size=32, camera="top_cap2")
    assert not result.success and result.steps == 500


def test_success_stats_by_hand():
    s = success_stats([True, False, True, True])
    assert s["mean"] == 0.75 and s["n"] == 4
    assert s["stderr"] == pytest.approx(np.std([1, 0, 1, 1], ddof=1) / 2)
