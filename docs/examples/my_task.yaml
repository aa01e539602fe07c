# Settings of docs/examples/my_task.py's point_mass task (docs/own-task.md). Fields left out take
# the defaults of docs/configuration.md.
task: point_mass
method: r1
executor: local
rounds: 20
steps_per_round: 10
chains: 10
quench_rounds: 5
tempering_alpha: 5.0
repair:               # theta: the gains
  step_size: 1.0e-3
  potential_scale: 10.0
predict:              # phi: the disturbance
  step_size: 1.0e-3
  potential_scale: 10.0
evaluation:
  test_set_size: 1000
