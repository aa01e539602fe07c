"""Config loading: the paper's hyperparameters, overrides, and clear errors for bad input."""

import math
import re

import pytest

from pipeline.config import ConfigError, config_from_dict, load_config, parse_override


@pytest.mark.parametrize("task,ep_step,quench", [("power14", 1e-2, 25), ("power57", 1e-4, 20)])
def test_paper_hyperparameters(task, ep_step, quench):
    from pipeline.study import profile_overrides

    c = load_config(task, profile_overrides("paper")[task])
    assert (c.rounds, c.steps_per_round, c.chains) == (50, 10, 10)
    assert c.repair.step_size == 1e-6 and c.predict.step_size == ep_step
    assert c.repair.preconditioner == c.predict.preconditioner == "none"
    assert c.quench_rounds == quench and c.tempering_alpha == 5.0
    assert c.repair.grad_clip == 100.0 and c.method == "r1" and c.executor == "ray"


@pytest.mark.parametrize("task,ep_step", [("power57", 1e-4), ("grasp_box", 1e-3)])
def test_default_profile_adapts_from_the_research_step(task, ep_step):
    c = load_config(task)
    assert c.repair.step_size == c.predict.step_size == "auto"
    assert c.predict.initial_step_size == ep_step
    assert c.repair.preconditioner == c.predict.preconditioner == "block"
    assert c.theta_prior.kind == "auto" and c.executor == "ray"
    assert c.adaptation.rounds_for(c.rounds) == max(1, min(math.ceil(0.3 * c.rounds), c.rounds - 1))


def test_every_task_has_a_paper_profile_that_loads():
    from envs.registry import task_names
    from pipeline.study import profile_overrides

    paper = profile_overrides("paper")
    for task in task_names():
        if task in paper:
            c = load_config(task, paper[task])
            assert c.repair.step_size != "auto" and c.predict.step_size != "auto"


def test_overrides_and_types():
    c = load_config("power14", ["rounds=5", "quench_rounds=2", "repair.step_size=1e-5", "method=gd_r",
                                "predict.grad_clip=inf", "tempering_alpha=null"])
    assert c.rounds == 5 and c.repair.step_size == 1e-5 and c.method == "gd_r"
    assert math.isinf(c.predict.grad_clip) and c.tempering_alpha is None
    assert config_from_dict(c.to_dict()) == c
    assert parse_override("a.b=3") == ("a.b", 3)


@pytest.mark.parametrize("override,fragment", [
    (["roundz=5"], "unknown config key roundz"),
    (["repair.stepsize=1"], "repair.stepsize"),
    (["rounds=five"], "rounds must be an integer"),
    (["rounds=2.5"], "rounds must be an integer"),
    (["chains=0"], "chains must be > 0"),
    (["repair.step_size=-1e-3"], "repair.step_size must be > 0"),
    (["method=sgd"], "method must be one of r1, r0, gd_a, gd_r, l2c"),
    (["executor=slurm"], "executor must be one of local"),
    (["quench_rounds=60"], "quench_rounds must be between 0 and rounds=50"),
    (["quench_rounds=-1", "method=r0"], "quench_rounds must be >= 0"),
    (["repair=3"], "repair must be a mapping"),
    (["tracking.enabled=maybe"], "tracking.enabled must be true or false"),
    (["rounds"], "must look like key=value"),
    (["l2c.baseline_update_rate=2"], "l2c.baseline_update_rate"),
    (["repair.step_size=inf"], "repair.step_size must be > 0, finite"),
    (["tempering_alpha=.inf"], "tempering_alpha must be > 0, finite"),
    (["l2c.perturbation_stddev=inf"], "l2c.perturbation_stddev must be > 0, finite"),
    (["repair.prior_weight=0"], "repair.prior_weight must be > 0, finite"),
    (["seed=4294967296"], "seed must be an integer in [0, 2**32 - 1]"),
    (["repair.step_size=fast"], "repair.step_size must be a number"),
    (["repair.preconditioner=diagonal"], "repair.preconditioner must be one of none, block"),
    (["theta_prior.kind=flat"], "theta_prior.kind must be one of auto, task, gaussian"),
    (["theta_prior.relative_scale=0"], "theta_prior.relative_scale must be > 0"),
    (["predict.target_acceptance=1.5"], "predict.target_acceptance must be null"),
    (["adaptation.warmup_rounds=0"], "adaptation.warmup_rounds must be a positive integer or 'auto'"),
    (["task=power57"], "task 'power57' has its own settings in power57.yaml"),
])
def test_bad_values_name_the_field(override, fragment):
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_config("power14", override)


def test_unknown_task_lists_known_tasks():
    with pytest.raises(ConfigError, match="known tasks: .*power14.*power57"):
        load_config("power99")


def test_yaml_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("task: power14\nrounds: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config("power14", path=bad)
    extra = tmp_path / "extra.yaml"
    extra.write_text("task: power14\nrepair:\n  step_size: 1.0e-6\n  momentum: 0.9\n")
    with pytest.raises(ConfigError, match="repair.momentum"):
        load_config("power14", path=extra)


def test_non_quenching_method_ignores_quench_rounds():
    c = load_config("power57", ["method=r0", "rounds=5"])  # the README's example
    assert c.rounds == 5 and c.quench_rounds == 20


def test_prior_weight_reaches_the_round_settings_of_its_population_only():
    from pipeline.coordinator import round_settings
    settings = round_settings(load_config("power14", ["repair.prior_weight=1e4"]))
    assert settings["repair"].prior_weight == 1e4 and settings["predict"].prior_weight == 1.0
