# One experiment submitted to the RayCluster `radium` (raycluster.yaml). The entrypoint is the
# same command as on a laptop; inside the cluster RAY_ADDRESS is set, so the coordinator joins
# it instead of starting a local Ray. Results: MLflow (radium-mlflow) and /shared/project/runs.
# Resume an interrupted run by submitting the same job with `--resume <run_id>` appended.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: radium-power57-r1
spec:
  clusterSelector:
    ray.io/cluster: radium
  entrypoint: >-
    python -m pipeline experiment power57 --method r1 --seed 0 --no-progress
    executor=ray ray.chains_per_actor=1 tracking.uri=http://radium-mlflow:5000
  submissionMode: K8sJobMode
