"""The batched JAX power flow against pandapower's Newton-Raphson, plus its sparse LU and gradients.

Why: the power tasks are only as good as the flow; pandapower on the same MATPOWER data is the
independent reference. Max errors are printed (run with -s to see them).
"""

from __future__ import annotations

import functools
import logging
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.power import sparse_lu
from envs.power.case_data import BR_R, BR_X, SHIFT, TAP, load_case, scaled_ppc
from envs.registry import make_task

N_DRAWS = 20
VM_TOL, VA_TOL = 1e-4, 1e-3


class PandapowerReference:
    """pandapower net built by from_ppc from the same PYPOWER case; setpoints and line
    strengths are written into its tables (series impedance / strength, charging untouched)."""

    def __init__(self, case: str):
        warnings.filterwarnings("ignore")
        logging.getLogger("pandapower").setLevel(logging.ERROR)
        from pandapower.converter.pypower.from_ppc import from_ppc
        self.data = data = load_case(case)
        ppc = scaled_ppc(case)
        ppc["bus"][:, 9] = 138.0                       # baseKV: avoids a division by zero
        self.net = net = from_ppc(ppc, f_hz=60)
        br = ppc["branch"]
        self.is_trafo = ((br[:, TAP] != 0) & (br[:, TAP] != 1)) | (br[:, SHIFT] != 0)
        assert len(net.trafo) == self.is_trafo.sum() and len(net.line) == (~self.is_trafo).sum()
        assert np.array_equal(net.line.from_bus.values, br[~self.is_trafo, 0].astype(int))
        assert np.array_equal(net.trafo.hv_bus.values, br[self.is_trafo, 0].astype(int))
        ids = data.bus_ids
        self.slack = int(np.flatnonzero(data.gen_bus == data.ref_bus)[0])
        self.pv_gens = np.array([g for g in range(data.n_gen) if g != self.slack])
        assert np.array_equal(net.gen.bus.values, ids[data.gen_bus[self.pv_gens]])
        assert np.array_equal(net.ext_grid.bus.values, [ids[data.ref_bus]])
        self.load_rows = {b: r for r, b in enumerate(net.load.bus.values)}
        assert sorted(self.load_rows) == sorted(ids[data.load_bus])
        self.base = {k: net[t][k].values.copy() for t, k in (
            ("line", "r_ohm_per_km"), ("line", "x_ohm_per_km"),
            ("trafo", "vk_percent"), ("trafo", "vkr_percent"))}
        self.bus_order = np.array([list(net.bus.index).index(b) for b in ids])

    def solve(self, split: dict, strength: np.ndarray):
        import pandapower as pp
        net, d, base = self.net, self.data, self.data.base_mva
        net.gen["p_mw"] = base * split["gen_p"][self.pv_gens]
        net.gen["vm_pu"] = split["gen_vm"][self.pv_gens]
        net.ext_grid["vm_pu"] = split["gen_vm"][self.slack]
        rows = [self.load_rows[b] for b in d.bus_ids[d.load_bus]]
        net.load.loc[net.load.index[rows], "p_mw"] = base * split["load_p"]
        net.load.loc[net.load.index[rows], "q_mvar"] = base * split["load_q"]
        k_line, k_tr = strength[~self.is_trafo], strength[self.is_trafo]
        net.line["r_ohm_per_km"] = self.base["r_ohm_per_km"] / k_line
        net.line["x_ohm_per_km"] = self.base["x_ohm_per_km"] / k_line
        net.trafo["vk_percent"] = self.base["vk_percent"] / k_tr
        net.trafo["vkr_percent"] = self.base["vkr_percent"] / k_tr
        try:
            pp.runpp(net, algorithm="nr", tolerance_mva=1e-9, init="flat", max_iteration=50,
                     calculate_voltage_angles=True, numba=False)
        except Exception:                                 # LoadflowNotConverged
            return False, None, None
        res = net.res_bus.iloc[self.bus_order]
        return bool(net.converged), res.vm_pu.values, np.deg2rad(res.va_degree.values)


def nominal_theta(task, case: str) -> np.ndarray:
    d = load_case(case)
    return np.concatenate([d.gen_pg, d.gen_vg, d.pd[d.load_bus], d.qd[d.load_bus]]).astype(np.float32)


@functools.lru_cache(maxsize=None)
def kernels(name: str):
    """Compiled once per task and module: simulate on N_DRAWS + 1 pairs, value and gradients."""
    task = make_task(name)
    simulate = jax.jit(jax.vmap(task.simulate))
    grad = jax.jit(jax.value_and_grad(lambda th, ph: jnp.sum(task.cost_batch(th, ph)), argnums=(0, 1)))
    return task, simulate, grad


@pytest.fixture(scope="module", params=["case14", "case57"])
def agreement(request):
    case = request.param
    task, simulate, _ = kernels({"case14": "power14", "case57": "power57"}[case])
    theta = np.concatenate([nominal_theta(task, case)[None],
                            np.asarray(task.init_theta(jax.random.key(3), N_DRAWS))])
    phi = np.concatenate([np.full((1, task.phi_dim), 20.0, np.float32),     # intact network
                          np.asarray(task.sample_phi(jax.random.key(4), N_DRAWS))])
    out = simulate(jnp.asarray(theta), jnp.asarray(phi))
    return case, task, theta, phi, jax.tree.map(np.asarray, out)


def test_matches_pandapower(agreement):
    case, task, theta, phi, out = agreement
    ref = PandapowerReference(case)
    vm_err, va_err, skipped = [], [], 0
    for i in range(len(theta)):
        ok, vm, va = ref.solve(task.split_theta(theta[i].astype(np.float64)),
                               out["line_strength"][i].astype(np.float64))
        if not (ok and out["converged"][i]):
            assert ok == bool(out["converged"][i]), (
                f"draw {i}: pandapower converged {ok}, jax {out['converged'][i]}")
            skipped += 1
            continue
        vm_err.append(np.abs(vm - out["vm"][i]).max())
        va_err.append(np.abs(va - out["va"][i]).max())
    print(f"\n{case}: {len(vm_err)} flows compared ({skipped} non-converged of {len(theta)}): "
          f"max |dvm| {max(vm_err):.2e} p.u., max |dva| {max(va_err):.2e} rad "
          f"(intact network: {vm_err[0]:.2e}, {va_err[0]:.2e})")
    assert len(vm_err) >= len(theta) - 2
    assert max(vm_err) < VM_TOL and max(va_err) < VA_TOL


def test_outputs_are_consistent(agreement):
    """Slack P balances the losses; gen Q and |V| come out in case order and units."""
    case, task, theta, phi, out = agreement
    d = load_case(case)
    assert np.all(out["converged"])
    assert out["gen_p"].shape == (len(theta), d.n_gen) and out["vm"].shape == (len(theta), d.n_bus)
    losses = out["gen_p"].sum(1) - out["bus_pd"].sum(1)            # MW, incl. shunt GS (0 here)
    assert np.all(losses > 0) and np.all(losses < 0.2 * out["bus_pd"].sum(1))
    from pypower.api import ppoption, runpf
    res, ok = runpf(scaled_ppc(case), ppoption(VERBOSE=0, OUT_ALL=0))    # the case as given
    assert ok
    np.testing.assert_allclose(losses[0], res["gen"][:, 1].sum() - res["bus"][:, 2].sum(), atol=0.01)
    np.testing.assert_allclose(out["gen_q"][0], res["gen"][:, 2], atol=0.01)
    np.testing.assert_allclose(out["load_p"], 100.0 * theta[:, 2 * d.n_gen:2 * d.n_gen + d.n_load],
                               rtol=1e-6)
    gen_vm = theta[:, d.n_gen:2 * d.n_gen]
    np.testing.assert_allclose(out["vm"][:, d.gen_bus], gen_vm, atol=1e-6)
    assert np.all(out["max_mismatch"] < 1e-4)


def test_sparse_lu_solves_and_transposes():
    rng = np.random.default_rng(0)
    n, batch = 30, 3
    pattern = rng.random((n, n)) < 0.1
    plan = sparse_lu.plan_lu(pattern)
    full = pattern | pattern.T | np.eye(n, dtype=bool)
    dense = np.where(full[..., None], rng.normal(size=(n, n, batch)), 0.0)
    dense[np.arange(n), np.arange(n)] += 8.0
    permuted = dense[np.ix_(plan.perm, plan.perm)]
    a = jnp.asarray(permuted[plan.rows, plan.cols], jnp.float32)
    b = rng.normal(size=(n, batch)).astype(np.float32)
    @jax.jit
    def run(a, b):
        lu = sparse_lu.factor(plan, a)
        return (sparse_lu.solve(plan, lu, b), sparse_lu.solve_transpose(plan, lu, b),
                sparse_lu.matvec(plan, a, b))

    x, z, ab = map(np.asarray, run(a, jnp.asarray(b)))
    for j in range(batch):
        np.testing.assert_allclose(permuted[:, :, j] @ x[:, j], b[:, j], atol=1e-4)
        np.testing.assert_allclose(permuted[:, :, j].T @ z[:, j], b[:, j], atol=1e-4)
    np.testing.assert_allclose(ab, np.einsum("ijb,jb->ib", permuted, b), atol=1e-4)
    assert plan.n_levels < n


def _outage_index(task, a: int, b: int) -> int:
    m = task.metadata
    return next(i for i, (f, t) in enumerate(zip(m["branch_from_ids"], m["branch_to_ids"]))
                if {f, t} == {a, b})


def test_implicit_gradient_matches_backprop_through_newton():
    """IFT gradients (one transposed solve) equal backprop through all Newton iterations (case14:
    the same code as case57, at a fraction of the compile time of the unrolled reverse pass)."""
    from envs.power.task import make_power_task
    task, unrolled = make_task("power14"), make_power_task("case14", gradient="unrolled")
    theta = task.init_theta(jax.random.key(7), 4)
    phi = task.sample_phi(jax.random.key(8), 4).at[:, ::4].set(0.5)     # some weakened lines
    (v1, (gt1, gp1)), (v2, (gt2, gp2)) = (
        jax.jit(jax.value_and_grad(lambda th, ph: jnp.sum(t.cost_batch(th, ph)), argnums=(0, 1)))(
            theta, phi) for t in (task, unrolled))
    rel = lambda a, b: float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))
    print(f"\nIFT vs unrolled: value {abs(float(v1 - v2)) / abs(float(v2)):.1e}, "
          f"d/dtheta {rel(gt1, gt2):.1e}, d/dphi {rel(gp1, gp2):.1e} (relative)")
    assert rel(gt1, gt2) < 1e-3 and rel(gp1, gp2) < 1e-3
    np.testing.assert_allclose(float(v1), float(v2), rtol=1e-5)


def test_nonconverged_flow_is_finite_and_high():
    """Near-outages of 32-33 and 35-36 leave no power-flow solution on case57: flagged, cost
    J_fail, zero gradient, finite outputs; the other draws in the batch are unaffected."""
    task, simulate, grad = kernels("power57")
    n = N_DRAWS + 1
    theta = task.init_theta(jax.random.key(1), n)
    phi = task.sample_phi(jax.random.key(2), n)
    phi = phi.at[0, _outage_index(task, 32, 33)].set(-10.0)
    phi = phi.at[1, _outage_index(task, 35, 36)].set(-10.0)
    sim = simulate(theta, phi)
    assert not bool(sim["converged"][0]) and not bool(sim["converged"][1])
    assert bool(jnp.all(sim["converged"][2:]))
    J = sim["cost"]
    assert bool(jnp.all(jnp.isfinite(J)))
    np.testing.assert_allclose(np.asarray(J[:2]), task.metadata["nonconverged_cost"], rtol=1e-6)
    assert float(J[0]) > 10 * task.failure_level
    for key in ("vm", "va", "gen_p", "gen_q", "max_mismatch"):
        assert bool(jnp.all(jnp.isfinite(sim[key])))
    value, (gt, gp) = grad(theta, phi)
    np.testing.assert_allclose(float(value), float(jnp.sum(J)), rtol=1e-5)
    assert bool(jnp.all(jnp.isfinite(gt)) & jnp.all(jnp.isfinite(gp)))
    assert float(jnp.abs(gt[:2]).max()) == 0.0 and float(jnp.abs(gp[:2]).max()) == 0.0
    assert float(jnp.abs(gt[2:]).max()) > 0.0
    print(f"\nnon-converged: max |mismatch| of the last iterate {np.asarray(sim['max_mismatch'][:2])}")
