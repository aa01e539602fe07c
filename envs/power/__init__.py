"""Power-grid dispatch tasks (IEEE 14/57-bus, MATPOWER data): case data, sparse LU, batched flow, Task.

Why a package: `envs.registry` builds `power14` / `power57` from `envs.power.task.make_power_task`.
"""
