"""DataConfig refuses a bad field at construction, naming it (the library path, not only the CLI's checks)."""

import pytest

from slide.data import DataConfig


@pytest.mark.parametrize(
    ("field", "bad", "words"),
    [
        ("trajectories", 0, "DataConfig.trajectories must be an integer >= 1"),
        ("trajectories", 2.5, "DataConfig.trajectories"),
        ("trajectories", True, "DataConfig.trajectories"),
        ("seed", -1, "DataConfig.seed must be an integer >= 0"),
        ("seed", 2**63, "DataConfig.seed"),
        ("history_steps", 0, "DataConfig.history_steps"),
        ("pred_steps", -3, "DataConfig.pred_steps"),
        ("plan_steps", "20", "DataConfig.plan_steps"),
        ("robot_goal_hazard", 1.5, "DataConfig.robot_goal_hazard"),
        ("robot_goal_hazard", float("nan"), "DataConfig.robot_goal_hazard"),
        ("human_kind", "sleepy", "unknown human 'sleepy'"),
        ("robot_mix", (("nominal", float("inf")),), "robot_mix weight of nominal"),
        ("robot_mix", (("teleport", 1.0),), "unknown data controller 'teleport'"),
        ("robot_mix", (), "at least one"),
    ],
)
def test_a_bad_field_is_refused_by_name(field, bad, words):
    with pytest.raises(ValueError, match=words):
        DataConfig(**{field: bad})


def test_the_defaults_and_the_edges_of_each_range_are_accepted():
    DataConfig()
    DataConfig(trajectories=1, seed=0, robot_goal_hazard=0.0, history_steps=1, pred_steps=1, plan_steps=1)
    DataConfig(seed=2**63 - 1, robot_goal_hazard=1.0, human_kind="adversarial")
    assert DataConfig(**DataConfig(trajectories=7).to_dict()) == DataConfig(trajectories=7)


def test_the_plan_must_cover_the_prediction_horizon():
    with pytest.raises(ValueError, match=r"DataConfig.plan_steps \(5\) must be >= pred_steps \(10\)"):
        DataConfig(plan_steps=5)
