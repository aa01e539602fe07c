"""The MLflow store as a user first sees it: experiments open on the runs table, runs are named
after what they ran. Each test writes to a throw-away SQLite store."""

from __future__ import annotations

from mlflow.tracking import MlflowClient

from pipeline.tracking import (EXPERIMENT_KIND, EXPERIMENT_KIND_TAG, MlflowTracker,
                               run_display_name)

EXPERIMENT_TAGS = {"task": "power14", "method": "r1", "seed": "3", "radium.run_id": "20260101-x",
                   "executor": "ray"}


def test_a_new_experiment_is_tagged_to_open_on_its_runs_table(isolated_project):
    uri = f"sqlite:///{isolated_project / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "radium-power14", "20260101-x", EXPERIMENT_TAGS)
    experiment = MlflowClient(tracking_uri=uri).get_experiment(tracker.experiment_id)
    assert experiment.tags[EXPERIMENT_KIND_TAG] == "custom_model_development" == EXPERIMENT_KIND


def test_an_experiment_created_without_a_kind_gets_it_and_a_chosen_kind_stays(isolated_project):
    uri = f"sqlite:///{isolated_project / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    untagged = client.create_experiment("older")  # as the store holds it from earlier versions
    chosen = client.create_experiment("chosen", tags={EXPERIMENT_KIND_TAG: "genai_development"})
    MlflowTracker(uri, "older", "a", {})
    MlflowTracker(uri, "chosen", "b", {})
    assert client.get_experiment(untagged).tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    assert client.get_experiment(chosen).tags[EXPERIMENT_KIND_TAG] == "genai_development"


def test_runs_are_named_task_method_seed_executor(isolated_project):
    uri = f"sqlite:///{isolated_project / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "radium-power14", "20260101-x", EXPERIMENT_TAGS)
    run = MlflowClient(tracking_uri=uri).get_run(tracker.run_id)
    assert run.info.run_name == "power14-r1-s3-ray"
    assert run.data.tags["radium.run_id"] == "20260101-x"  # the run folder stays findable


def test_a_run_whose_tags_do_not_say_what_ran_keeps_its_given_name():
    assert run_display_name("sweep-20260101-x", {"task": "power14", "radium.sweep_id": "s"}) \
        == "sweep-20260101-x"
    assert run_display_name("pretrain-highway-seed0", {"task": "highway"}) == "pretrain-highway-seed0"
    assert run_display_name("x", {"task": "power57", "method": "gd_a", "seed": "0"}) == "power57-gd_a-s0"


def test_make_mlflow_ui_prints_the_address_of_each_runs_table(isolated_project, capsys):
    from pipeline.tracking import print_runs_table_links

    uri = f"sqlite:///{isolated_project / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "radium-power14", "20260101-x", EXPERIMENT_TAGS)
    print_runs_table_links(uri, "http://127.0.0.1:5000")
    out = capsys.readouterr().out
    assert (f"radium-power14: http://127.0.0.1:5000/#/experiments/{tracker.experiment_id}"
            "?workflowType=machine_learning") in out
    assert "Default" not in out
