# The MLflow tracking server the coordinator (and only the coordinator) logs to.
# One worker process is enough for one coordinator per run.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: radium-mlflow
spec:
  replicas: 1
  selector:
    matchLabels: {app: radium-mlflow}
  template:
    metadata:
      labels: {app: radium-mlflow}
    spec:
      containers:
        - name: mlflow
          image: radium-pipeline:0.1.0
          command: ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000", "--workers", "1",
                    "--backend-store-uri", "sqlite:////shared/mlflow/mlflow.db",
                    "--artifacts-destination", "/shared/mlflow/artifacts", "--serve-artifacts"]
          env:
            - {name: MLFLOW_SERVER_ENABLE_JOB_EXECUTION, value: "false"}
          ports:
            - containerPort: 5000
          volumeMounts:
            - {name: shared, mountPath: /shared}
      volumes:
        - name: shared
          persistentVolumeClaim: {claimName: radium-shared}
---
apiVersion: v1
kind: Service
metadata:
  name: radium-mlflow
spec:
  selector: {app: radium-mlflow}
  ports:
    - port: 5000
      targetPort: 5000
