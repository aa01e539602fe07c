"""`make render` and the run views of vision tasks, on a tiny camera task (a sphere seen at 6x6)."""

import jax.numpy as jnp
import numpy as np
import pytest

from envs import Task, register_task
from envs.registry import _REGISTRY
from envs.render import Plane, RenderConfig, Scene, Sphere, look_at, render_depth
from envs.task import blocks_from_sizes
from pipeline.cli import main
from pipeline.views import contact_sheet, has_camera

CFG = RenderConfig(width=6, height=6, march_steps=12, shadow_steps=0, max_dist=20.0)


def _toy_task() -> Task:
    """theta = the camera's height, phi = the sphere's x: depth images over 3 steps moving closer."""
    def simulate(theta, phi):
        depths = []
        for k in range(3):
            scene = Scene((Sphere(jnp.stack([phi[0] - k, 0.0, 1.0]), jnp.float32(1.0), jnp.ones(3)),),
                          ground=Plane(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), jnp.ones(3)))
            cam = look_at(jnp.stack([-5.0, 0.0, theta[0]]), jnp.array([0.0, 0.0, 1.0]))
            depths.append(render_depth(scene, cam, CFG))
        depth = jnp.stack(depths)
        return {"camera_depth": depth, "cost": jnp.mean(depth)}

    return Task(name="camera_toy", theta_dim=1, phi_dim=1, failure_level=5.0,
                theta_blocks=blocks_from_sizes([("height", 1, "m", "")]),
                phi_blocks=blocks_from_sizes([("sphere_x", 1, "m", "")]),
                init_theta=lambda key, n: jnp.full((n, 1), 1.5),
                sample_phi=lambda key, n: 2.0 + jnp.zeros((n, 1)),
                theta_logprior=lambda t: -0.5 * jnp.sum((t - 1.5) ** 2),
                phi_logprior=lambda p: -0.5 * jnp.sum((p - 2.0) ** 2),
                cost=lambda t, p: simulate(t, p)["cost"], simulate=simulate)


@pytest.fixture(scope="module")
def toy():
    if "camera_toy" not in _REGISTRY:
        register_task("camera_toy", _toy_task)
    from envs import make_task
    return make_task("camera_toy")


def test_contact_sheet_layout():
    frames = {"camera_rgb": np.random.default_rng(0).uniform(size=(10, 4, 5, 3)),
              "camera_depth": np.linspace(1, 2, 10 * 20).reshape(10, 4, 5)}
    sheet = contact_sheet(frames, columns=3, scale=2, gap=1)
    assert sheet.dtype == np.uint8 and sheet.shape == (2 * (4 * 2 + 1), 3 * (5 * 2 + 1), 3)
    with pytest.raises(ValueError, match="no camera images"):
        contact_sheet({}, columns=3)


def test_has_camera(toy):
    from envs import make_task
    assert has_camera(toy)
    assert not has_camera(make_task("power14"))


def test_render_cli_writes_png(toy, tmp_path, capsys):
    out = tmp_path / "view.png"
    assert main(["render", "camera_toy", "--out", str(out), "--columns", "3"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 100
    assert "3 frames of 6x6" in capsys.readouterr().out
    assert main(["render", "power14", "--out", str(tmp_path / "x.png")]) == 2
    assert "no camera" in capsys.readouterr().err and not (tmp_path / "x.png").exists()


def test_render_cli_default_is_outside_the_committed_docs(toy, isolated_project, capsys):
    """Without --out the sheet goes to renders/<task>-seed<s>.png (ignored by git), so trying
    seeds never overwrites docs/images/ (`make docs-images` writes those)."""
    assert main(["render", "camera_toy", "--seed", "3", "--columns", "2"]) == 0
    made = isolated_project / "renders" / "camera_toy-seed3.png"
    assert made.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(made) in capsys.readouterr().out
    assert not (isolated_project / "docs").exists()


def test_experiment_logs_views(toy, isolated_project):
    from mlflow.tracking import MlflowClient

    from pipeline.config import config_path, load_config
    from pipeline.coordinator import run_experiment

    # r0 (gradient-free): the views do not depend on the method, and the renderer's reverse pass
    # would cost a 12 s compile here (tests/test_render.py checks it)
    overrides = ["task=camera_toy", "method=r0", "executor=local", "rounds=2", "steps_per_round=2", "chains=2",
                 "quench_rounds=0", "evaluation.test_set_size=8", "output.progress=false",
                 "output.export_bundle=false"]
    config = load_config("camera_toy", overrides, path=config_path("power14"))
    result = run_experiment(config)
    for label in ("initial", "repaired"):
        assert (result.run_dir / "views" / f"{label}_worst_failure.png").stat().st_size > 100
    client = MlflowClient(result.summary["mlflow"]["tracking_uri"])
    names = [f.path for f in client.list_artifacts(result.summary["mlflow"]["run_id"], "views")]
    assert sorted(names) == ["views/initial_worst_failure.png", "views/repaired_worst_failure.png"]
    # output.views=false: no rendering at the end (the same kernels, from this process's cache)
    quiet = run_experiment(load_config("camera_toy", overrides + ["output.views=false", "tracking.enabled=false"],
                                       path=config_path("power14")))
    assert not (quiet.run_dir / "views").exists()
