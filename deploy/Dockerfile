# The image every Ray pod runs: Ray's own CPU image (same Ray and Python as requirements.lock)
# plus this project, installed from the runtime lock (hashed; no test or simulator packages, those
# are in requirements-dev.lock). Build from the repository root:
#   docker build -f deploy/Dockerfile -t radium-pipeline:0.1.0 .
FROM rayproject/ray:2.61.0-py311-cpu
WORKDIR /opt/radium
COPY requirements.lock pyproject.toml README.md ./
RUN pip install --no-cache-dir --require-hashes -r requirements.lock
COPY radium_core ./radium_core
COPY envs ./envs
COPY pipeline ./pipeline
COPY hardware_export ./hardware_export
COPY conf ./conf
RUN pip install --no-cache-dir --no-deps --no-build-isolation -e .
