"""Search (hide-and-seek) tasks: seekers' Bézier paths (theta) against hiders' paths (phi).

Why a package: `envs.registry` builds `search3v5` / `search6v10` / `search12v20` from
`envs.search.task.make_search_task`; the rollout and detection cost live in `envs.search.game`.
"""
