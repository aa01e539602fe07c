"""Tasks: pure, differentiable simulators with priors behind one interface (`envs.task.Task`)."""

from envs.registry import TASK_NAMES, make_task, register_task, task_names
from envs.task import Block, Task

__all__ = ["Block", "Task", "TASK_NAMES", "make_task", "register_task", "task_names"]
