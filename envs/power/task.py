"""Security-constrained AC dispatch on IEEE 14/57-bus networks as an `envs.task.Task`.

Why: the RADIUM power benchmark. theta = dispatch [gen_p, gen_vm, load_p, load_q] (p.u.; loads
are positive consumption, up to a 30 % cut), phi = one value s per branch, line strength
sigmoid(2 s) scaling its series admittance, s ~ N(-Phi^-1(0.01), 1) so P(s < 0) = 1 %.

J = generation cost + penalty * (sum of limit violations, p.u.), as the research code, except:
the slack generator is costed and limit-checked at its ACTUAL output from the flow (the research
code costs its theta setpoint and ignores its real output), so the slack's gen_p entry of theta
is only its schedule and does not enter J (its prior still applies). Violations: every
generator's P and Q (from the flow) against [PMIN, PMAX] / [QMIN, QMAX], the dispatched loads
against their ranges, |V| at every bus against [VMIN, VMAX]. A power flow that does not converge
(no solution exists for some near-outage line strengths) costs the fixed
J_fail = max generation cost over the box + penalty * `nonconverged_violation` (10 p.u., about
5000: a voltage collapse scores worse than nearly any converged dispatch, so repair chains never
prefer "no solution" to a large violation), with zero gradient. Generation cost: sum_g c2 P_g^2 + (c1_g / baseMVA) P_g, P in p.u. (c2 not rescaled;
gencost's constant term is excluded, and is zero in both cases).
"""

from __future__ import annotations

import statistics

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import priors
from envs.power.case_data import SOURCE, load_case
from envs.power.powerflow import F32, plan_flow, power_flow
from envs.task import Task, blocks_from_sizes

FAILURE_LEVELS = {"case14": 4.0, "case57": 6.0}
EXPECTED = {"case14": (5, 11, 20), "case57": (7, 42, 80)}   # generators, loads, branches
PRIOR_SHARPNESS = 50.0
LINE_FAILURE_PROBABILITY = 0.01


def make_power_task(case: str, penalty: float = 500.0, n_iter: int = 7, tol: float = 1e-4,
                    nonconverged_violation: float = 10.0, gradient: str = "implicit") -> Task:
    """The task "power14" / "power57" for case "case14" / "case57". n_iter Newton iterations
    (the last one differentiable), converged when max |mismatch| < tol p.u.; gradient="unrolled"
    backpropagates through all iterations instead (slower; for checks)."""
    if case not in FAILURE_LEVELS:
        raise ValueError(f"unknown power case {case!r}; known cases: {', '.join(FAILURE_LEVELS)}")
    data = load_case(case)
    ng, nl, nbr = data.n_gen, data.n_load, data.n_branch
    if (ng, nl, nbr) != EXPECTED[case]:
        raise AssertionError(f"{case}: (generators, loads, branches) = {(ng, nl, nbr)}, "
                             f"expected {EXPECTED[case]}")
    plan = plan_flow(data)
    blocks = blocks_from_sizes([
        ("gen_p", ng, "p.u.",
         "active power of every generator, case order (the slack's: schedule only)"),
        ("gen_vm", ng, "p.u.", "voltage magnitude setpoint at each generator's bus"),
        ("load_p", nl, "p.u.", "active power consumed by each dispatchable load (bus order)"),
        ("load_q", nl, "p.u.", "reactive power consumed by each dispatchable load (bus order)"),
    ])
    phi_blocks = blocks_from_sizes([
        ("line_state", nbr, "1",
         "per branch (case order): strength sigmoid(2 s) scales its series admittance"),
    ])
    theta_dim, phi_dim = 2 * ng + 2 * nl, nbr
    assert theta_dim == {"case14": 32, "case57": 98}[case] and phi_dim == nbr

    vb = data.gen_bus
    lo = np.concatenate([data.gen_pmin, data.vmin[vb], data.load_p_min, data.load_q_min])
    hi = np.concatenate([data.gen_pmax, data.vmax[vb], data.load_p_max, data.load_q_max])
    lo32, hi32 = jnp.asarray(lo, F32), jnp.asarray(hi, F32)
    mu = -statistics.NormalDist().inv_cdf(LINE_FAILURE_PROBABILITY)  # (scipy.stats: 2 s to import)

    c2, c1 = (jnp.asarray(v, F32)[:, None] for v in (data.cost_c2, data.cost_c1))
    gen_cost_max = float(np.sum(np.maximum(
        data.cost_c2 * data.gen_pmin ** 2 + data.cost_c1 * data.gen_pmin,
        data.cost_c2 * data.gen_pmax ** 2 + data.cost_c1 * data.gen_pmax)))
    j_fail = gen_cost_max + penalty * nonconverged_violation
    col = lambda v: jnp.asarray(v, F32)[:, None]
    pmin, pmax, qmin, qmax = map(col, (data.gen_pmin, data.gen_pmax, data.gen_qmin, data.gen_qmax))
    vmin, vmax = col(data.vmin), col(data.vmax)
    lmin = col(np.concatenate([data.load_p_min, data.load_q_min]))
    lmax = col(np.concatenate([data.load_p_max, data.load_q_max]))

    # Jitted on its own so eager callers (simulate in an exporter, tests) run compiled code;
    # inside an outer jit / grad / vmap it is simply inlined.
    flow_fn = jax.jit(functools.partial(power_flow, plan, n_iter=n_iter, tol=tol,
                                        gradient=gradient))

    def outcome(theta, phi):
        """Flow and cost terms for theta (B, theta_dim), phi (B, phi_dim); batch-last inside."""
        th, ph = jnp.asarray(theta, F32).T, jnp.asarray(phi, F32).T
        gen_p, gen_vm = th[:ng], th[ng:2 * ng]
        loads = th[2 * ng:]
        strength = jax.nn.sigmoid(2.0 * ph)
        flow = flow_fn(gen_p, gen_vm, loads[:nl], loads[nl:], strength)
        relu = jax.nn.relu
        viol = (jnp.sum(relu(pmin - flow.gen_p) + relu(flow.gen_p - pmax), 0)
                + jnp.sum(relu(qmin - flow.gen_q) + relu(flow.gen_q - qmax), 0)
                + jnp.sum(relu(lmin - loads) + relu(loads - lmax), 0)
                + jnp.sum(relu(vmin - flow.vm) + relu(flow.vm - vmax), 0))
        gcost = jnp.sum(c2 * flow.gen_p ** 2 + c1 * flow.gen_p, 0)
        cost = jnp.where(flow.converged, gcost + penalty * viol, j_fail)
        return flow, cost, gcost, viol, strength

    def cost_batch(theta, phi):
        """(B,) J for theta (B, theta_dim), phi (B, phi_dim): the fast batched kernel."""
        return outcome(theta, phi)[1]

    def cost(theta, phi):
        return cost_batch(theta[None], phi[None])[0]

    def simulate(theta, phi):
        """One pair's outcome as jax arrays: vm (p.u.), va (rad), gen_p/gen_q (MW/Mvar, every
        generator, slack from the flow), load_p/load_q (MW/Mvar consumed by the dispatchable
        loads), bus_pd/bus_qd (all buses), line_strength, converged, max_mismatch (p.u.),
        cost, generation_cost, violation (p.u. total)."""
        flow, cost_, gcost, viol, strength = outcome(theta[None], phi[None])
        base = data.base_mva
        return {
            "vm": flow.vm[:, 0], "va": flow.va[:, 0],
            "gen_p": base * flow.gen_p[:, 0], "gen_q": base * flow.gen_q[:, 0],
            "load_p": base * flow.load_p[data.load_bus, 0],
            "load_q": base * flow.load_q[data.load_bus, 0],
            "bus_pd": base * flow.load_p[:, 0], "bus_qd": base * flow.load_q[:, 0],
            "line_strength": strength[:, 0], "converged": flow.converged[0],
            "max_mismatch": flow.max_mismatch[0], "cost": cost_[0],
            "generation_cost": gcost[0], "violation": viol[0],
        }

    return Task(
        name={"case14": "power14", "case57": "power57"}[case],
        theta_dim=theta_dim, phi_dim=phi_dim, failure_level=FAILURE_LEVELS[case],
        theta_blocks=blocks, phi_blocks=phi_blocks,
        init_theta=lambda key, n: priors.uniform_sample(key, n, lo32, hi32),
        sample_phi=lambda key, n: priors.gaussian_sample(key, n, mu, 1.0, phi_dim),
        theta_logprior=lambda th: priors.smoothed_uniform_logpdf(th, lo32, hi32, PRIOR_SHARPNESS),
        phi_logprior=lambda ph: priors.gaussian_logpdf(ph, mu, 1.0),
        cost=cost, simulate=simulate, cost_batch=cost_batch,
        description=(f"Security-constrained AC dispatch on the IEEE {data.n_bus}-bus network "
                     f"({case}): theta = generator P and |V| setpoints and dispatchable loads, "
                     "phi = line strengths; J = generation cost + penalty * limit violations "
                     "from a Newton power flow (slack costed at its actual output)."),
        metadata={
            "case": case, "source": SOURCE, "base_mva": data.base_mva, "penalty": penalty,
            "bus_ids": data.bus_ids.tolist(), "ref_bus_id": int(data.bus_ids[data.ref_bus]),
            "gen_bus_ids": data.bus_ids[data.gen_bus].tolist(),
            "load_bus_ids": data.bus_ids[data.load_bus].tolist(),
            "branch_from_ids": data.bus_ids[data.br_from].tolist(),
            "branch_to_ids": data.bus_ids[data.br_to].tolist(),
            "theta_lower": lo.tolist(), "theta_upper": hi.tolist(),
            "phi_prior_mean": mu, "phi_prior_std": 1.0, "line_strength": "sigmoid(2 s)",
            "prior_sharpness": PRIOR_SHARPNESS, "newton_iterations": n_iter,
            "convergence_tol_pu": tol, "nonconverged_cost": j_fail,
            "slack_gen": plan.slack_gen, "units": "theta p.u.; simulate(): MW, Mvar, p.u., rad",
        },
    )
