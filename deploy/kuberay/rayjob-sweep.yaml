# The method x seed grid of one task as a RayJob: every cell is a Ray task on one CPU.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: radium-power57-sweep
spec:
  clusterSelector:
    ray.io/cluster: radium
  entrypoint: >-
    python -m pipeline sweep power57 --methods r1,r0,gd_a,gd_r,l2c --seeds 0,1,2,3
    tracking.uri=http://radium-mlflow:5000
  submissionMode: K8sJobMode
