"""Formation tasks: drones fly to a goal through an uncertain wind field, keeping a connected graph.

Why a package: `envs.registry` builds `formation5` / `formation10` from
`envs.formation.task.make_formation_task`; wind, connectivity and the rollout are modules here.
"""
