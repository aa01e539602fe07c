"""The pipeline's kernel tuning: block scales, the Gaussian weight prior, and step sizes that pool
and freeze after warm-up (pipeline.tuning)."""

import numpy as np
import pytest

from envs import make_task
from pipeline.config import ConfigError, load_config
from pipeline.coordinator import round_settings
from pipeline.tuning import (KernelOptions, StepSizes, fixed, kernel_options, layer_scale,
                             pooled_step_size, population_scale, resolve_theta_prior,
                             task_for_kernels, tuning_from_json, tuning_to_json)
from radium_core import adaptation
from radium_core.methods import get_method
from radium_core.preconditioning import block_scale
from radium_core.rounds import ChainTuning


def test_block_scale_takes_the_spread_then_the_rms_then_the_other_blocks():
    rng = np.random.default_rng(0)
    draws = np.concatenate([rng.normal(0, 3.0, (4000, 2)), np.full((4000, 3), 0.5),
                            np.zeros((4000, 1))], axis=1)
    scale = np.asarray(block_scale(draws, [2, 3, 1]))
    assert scale.shape == (6,)
    np.testing.assert_allclose(scale[:2], 3.0, rtol=0.05)  # spread of the draws
    np.testing.assert_allclose(scale[2:5], 0.5, rtol=1e-6)  # identical rows: the values' RMS
    assert scale[5] == pytest.approx(np.median([scale[0], scale[2]]), rel=1e-6)  # zero: the others'
    np.testing.assert_array_equal(np.asarray(block_scale(np.zeros((3, 4)), [2, 2])), 1.0)
    with pytest.raises(ValueError, match="add up to 3"):
        block_scale(draws, [1, 2])


def test_network_tasks_get_the_gaussian_prior_and_a_per_layer_scale():
    grasp, power = make_task("grasp_box"), make_task("power14")
    assert resolve_theta_prior(grasp, "auto") == "gaussian"
    assert resolve_theta_prior(power, "auto") == "task"
    with pytest.raises(ConfigError, match="theta_center"):
        resolve_theta_prior(power, "gaussian")
    scale = layer_scale(grasp)
    theta0 = np.asarray(grasp.theta_center)
    for block in grasp.theta_blocks[:3]:
        weights = theta0[block.start:block.stop]
        rms = np.sqrt(np.mean(weights**2))
        if rms > 0:
            np.testing.assert_allclose(scale[block.start:block.stop], rms, rtol=1e-5)
    np.testing.assert_array_equal(population_scale(grasp, "repair", "block"), scale)
    np.testing.assert_array_equal(population_scale(grasp, "predict", "none"), 1.0)
    assert population_scale(power, "repair", "block").shape == (power.theta_dim,)


def test_the_gaussian_prior_has_the_configured_relative_scale():
    """w / r^2 times -1/2 sum(((theta - theta0) / s)^2): a draw at theta0 + r s z scores -|z|^2 / 2."""
    config = load_config("grasp_box", ["theta_prior.relative_scale=0.1"])
    task = make_task("grasp_box")
    options = kernel_options(config, task)
    assert options["repair"] == KernelOptions("block", "gaussian")
    assert options["predict"].theta_prior == "task"
    weight = round_settings(config, options)["repair"].prior_weight
    assert weight == pytest.approx(100.0)
    prior = task_for_kernels(task, options["repair"]).theta_logprior
    z = np.random.default_rng(1).normal(size=task.theta_dim).astype(np.float32)
    theta = np.asarray(task.theta_center) + 0.1 * layer_scale(task) * z
    assert weight * float(prior(theta)) == pytest.approx(-0.5 * float(np.sum(z**2)), rel=1e-3)
    assert task_for_kernels(task, KernelOptions()) is task  # the paper's: the task's own prior


def test_step_sizes_adapt_in_warm_up_then_pool_and_freeze():
    config = load_config("power14", ["rounds=10", "chains=3", "quench_rounds=2",
                                     "predict.step_size=0.01"])
    steps = StepSizes(config, get_method("r1"))
    assert steps.warmup_rounds == 3
    assert steps.adapts("repair", 3) and not steps.adapts("repair", 4)
    assert not steps.adapts("predict", 1)  # a fixed number never adapts
    start = steps.initial("repair")
    np.testing.assert_array_equal(start.step_size, np.float32(config.repair.initial_step_size))
    np.testing.assert_array_equal(steps.initial("predict").step_size, np.float32(0.01))
    moved = ChainTuning(np.array([1e-3, 2e-3, 4e-3], np.float32),
                        start.dual_averaging._replace(
                            log_step_size_avg=np.log(np.array([1e-4, 1e-3, 1e-2], np.float32))))
    np.testing.assert_array_equal(steps.after_round("repair", 2, moved).step_size, moved.step_size)
    frozen = steps.after_round("repair", 3, moved)
    np.testing.assert_allclose(frozen.step_size, 1e-3, rtol=1e-5)  # geometric mean of 1e-4..1e-2
    assert pooled_step_size(moved) == pytest.approx(1e-3, rel=1e-5)
    summary = steps.summary({"repair": frozen, "predict": steps.initial("predict")})
    assert summary["repair"]["mode"] == "auto" and summary["predict"]["mode"] == "fixed"
    assert summary["repair"]["target_acceptance"] == 0.57 and summary["repair"]["warmup_rounds"] == 3
    assert summary["repair"]["acceptance_after_warmup"] is None  # no rounds given
    history = [{"round": r, "repair/metropolis_probability": p, "predict/metropolis_probability": 0.9}
               for r, p in enumerate([0.1, 0.2, 0.3, 0.5, 0.7], start=1)]
    summary = steps.summary({"repair": frozen, "predict": steps.initial("predict")}, history)
    assert summary["repair"]["acceptance_after_warmup"] == pytest.approx(0.6)  # rounds 4 and 5
    assert summary["predict"]["acceptance_after_warmup"] == pytest.approx(0.9)  # fixed: every round


def test_random_walk_targets_0_23_and_predict_reports_only_its_population():
    config = load_config("power14", ["rounds=10", "quench_rounds=2"])
    assert StepSizes(config, get_method("r0")).targets == {"repair": 0.23, "predict": 0.23}
    assert set(StepSizes(config, get_method("predict")).summary(
        {"repair": fixed(np.ones(10)), "predict": fixed(np.ones(10))})) == {"predict"}
    history = [{"round": r, "repair/metropolis_probability": 1.0} for r in range(1, 11)]
    gd = StepSizes(config, get_method("gd_r")).summary({"repair": fixed(np.ones(10))}, history)
    # a noise-free move is accepted with probability 1 wherever it is stable: its own rate says
    # nothing about the target, which it adapted on through MALA proposals
    assert gd["repair"]["adapted_on"] == "mala_proposal" and gd["repair"]["acceptance_after_warmup"] is None


@pytest.mark.parametrize("method, target", [("r0", None), ("r1", 0.85)])
def test_the_chains_steer_toward_the_target_the_summary_reports(isolated_project, method, target):
    """The target reaches the kernels, not only the summary: r0's random walk settles near its
    0.23 and MALA near a configured 0.85, far from MALA's default 0.57."""
    from pipeline.coordinator import run_experiment
    from toy_task import register_toy_task

    chosen = [f"{name}.target_acceptance={target}" for name in ("repair", "predict")] if target else []
    config = load_config("power14", [f"task={register_toy_task()}", f"method={method}", "executor=local",
                                     "rounds=8", "steps_per_round=25", "chains=4", "quench_rounds=1",
                                     "evaluation.test_set_size=16", "output.progress=false",
                                     "tracking.enabled=false", *chosen])
    expected = target or 0.23
    assert {name: s.target_acceptance for name, s in round_settings(config).items()} == \
        {"repair": expected, "predict": expected}
    steps = run_experiment(config).summary["step_sizes"]
    for name in ("repair", "predict"):
        assert steps[name]["target_acceptance"] == expected
        assert steps[name]["acceptance_after_warmup"] == pytest.approx(expected, abs=0.1)


def test_tuning_survives_the_checkpoint_json_exactly():
    rng = np.random.default_rng(2)
    tuning = ChainTuning(rng.random(5).astype(np.float32),
                         adaptation.DualAveragingState(*(rng.normal(size=5).astype(np.float32)
                                                         for _ in range(5))))
    back = tuning_from_json(tuning_to_json(tuning))
    np.testing.assert_array_equal(back.step_size, tuning.step_size)
    for name in adaptation.DualAveragingState._fields:
        np.testing.assert_array_equal(getattr(back.dual_averaging, name),
                                      getattr(tuning.dual_averaging, name))


def test_a_gaussian_prior_on_a_task_without_a_trained_policy_stops_before_any_work(tmp_path, monkeypatch,
                                                                                     capsys):
    from pipeline.cli import main

    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    assert main(["experiment", "power14", "--executor", "local", "theta_prior.kind=gaussian"]) == 2
    assert "error: theta_prior.kind=gaussian needs a task with a trained policy" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
