# Formation: 10 drones fly to a goal through a 1280-parameter wind field (envs/formation,
# docs/multiagent.md). Paper table and research run script (formation2d/run_experiments.sh, --n 10):
# 50 rounds x 50 steps, 5 chains, step 1.0e-4, gradient clip 100, L = 5, tempered (alpha 5),
# 20 quench rounds, both populations quenched. J* = 10.0 is the task's failure_level.
# Override any field: `make experiment TASK=formation10 ARGS="rounds=5"`.
task: formation10
method: r1            # r1 | r0 | gd_a | gd_r | l2c (| ula)
seed: 0
executor: ray         # ray (chains in Ray actors, see ray:) | local (all chains in this process)
rounds: 50            # N (the paper's M)
steps_per_round: 50   # K
chains: 5             # n, per population
quench_rounds: 20     # n_q (only r1 quenches)
quench_dps_only: false  # research formation script: quench the wind too
tempering_alpha: 5.0  # tau_i = 1 - exp(-alpha i / N); research formation runs use --temper (same)
repair:               # theta: drone control points (m)
  step_size: 1.0e-4
  grad_clip: 100.0
  potential_scale: 5.0
predict:              # phi: wind amplitudes and link-strength logits
  step_size: 1.0e-4
  grad_clip: 100.0
  potential_scale: 5.0
l2c:
  perturbation_stddev: 0.1
  baseline_update_rate: 0.5
evaluation:
  test_set_size: 1000
  test_every: 1
ray:                  # executor=ray only
  address: null       # null: $RAY_ADDRESS if set, else start a local Ray on this machine's cores
  chains_per_actor: auto  # n chains per actor (1: one actor per chain), or auto: min(chains, CPUs) actors per population
  max_restarts: 3     # actor deaths survived (restart, re-seed from the last round, run it again)
  pin_cpus: false     # bind actor k of each population to core k (auto: only on a local Ray this run starts)
