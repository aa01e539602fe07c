"""radium_core: pure-JAX RADIUM (failure prediction and repair by adversarial MCMC).

Library code only: pure functions over NamedTuple states, no jit, no I/O; callers jit whole loops.
"""

from radium_core import evaluation, keys, logdensity, methods, reinforce, rounds, samplers, schedules
from radium_core.evaluation import CostStatistics, clopper_pearson, cost_statistics
from radium_core.keys import PREDICT, REPAIR, InitKeys, chain_round_keys, init_keys
from radium_core.logdensity import (failure_potential, make_failure_logdensity, make_repair_logdensity,
                                    repair_potential)
from radium_core.methods import METHODS, Method, get_method
from radium_core.rounds import (PopulationInfo, RadiumTrace, RoundSchedule, RoundSettings, SamplerNumbers,
                                final_failures, final_policy, make_parametric_population_update,
                                make_population_update, make_radium, round_schedule, sampler_numbers,
                                select_final_policy)
from radium_core.samplers import SamplerState, StepInfo
from radium_core.schedules import is_quench_round, tempering

__all__ = [
    "evaluation", "keys", "logdensity", "methods", "reinforce", "rounds", "samplers", "schedules",
    "CostStatistics", "clopper_pearson", "cost_statistics",
    "PREDICT", "REPAIR", "InitKeys", "chain_round_keys", "init_keys",
    "failure_potential", "make_failure_logdensity", "make_repair_logdensity", "repair_potential",
    "METHODS", "Method", "get_method",
    "PopulationInfo", "RadiumTrace", "RoundSchedule", "RoundSettings", "SamplerNumbers", "final_failures",
    "final_policy", "make_parametric_population_update", "make_population_update", "make_radium",
    "round_schedule", "sampler_numbers", "select_final_policy",
    "SamplerState", "StepInfo", "is_quench_round", "tempering",
]
