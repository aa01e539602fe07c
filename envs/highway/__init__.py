"""AV highway tasks (`highway`, `highway_car`): an ego car overtaking two LQR-driven cars.

Why a package: envs.registry builds both from envs.highway.task.make_highway_task; the
policies (CNN, the car's exportable SimpleDepthPolicy) live in policy.py, training in pretrain.py.
"""
