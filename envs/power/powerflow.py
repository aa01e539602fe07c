"""Batched AC power flow (polar Newton-Raphson, float32) with implicit-function-theorem gradients.

Why: the power tasks need thousands of differentiable flows per second; every array is laid out
(entries, batch) with the batch LAST so each gather/scatter over Ybus/Jacobian entries vectorises
over the batch, and the Jacobian is factored by a static sparse LU planned once (`sparse_lu`).

Model (MATPOWER conventions): slack = the REF bus (angle fixed at the case's VA, |V| from the
setpoint), PV = the other generator buses (P and |V| fixed), PQ = the rest. Unknowns: angles at
non-ref buses, |V| at PQ buses; residual: P mismatch at non-ref buses, Q mismatch at PQ buses.
Gradients: n_iter Newton steps run under stop_gradient; the last one, from x* = x_{n-1}, is
then re-attached to the inputs by the implicit function theorem (dx = -J(x*)^-1 dF, Jacobian
held constant; a custom_jvp around jax.lax.custom_linear_solve), so the backward pass costs one
transposed sparse solve and the forward pass nothing extra. A flow is `converged` when
max |mismatch| < tol (and finite) both at x* and after the last step; a non-converged flow
reports the flat start with a zero residual and an identity Jacobian in that step, so its
outputs and gradients stay finite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.power import sparse_lu
from envs.power.case_data import CaseData

F32 = jnp.float32


@dataclass(frozen=True)
class FlowPlan:
    """Static structure of one network: Ybus entries, unknowns, Jacobian gathers, LU plan."""

    case: CaseData
    y_row: np.ndarray        # (nY,) bus i of Ybus entry e = (i, k)
    y_col: np.ndarray        # (nY,) bus k
    y_diag: np.ndarray       # (nY,) 1.0 where i == k
    y_fixed: np.ndarray      # (2, nY) [G; B] of charging and shunts (strength-independent)
    yl_entry: np.ndarray     # (4 n_branch,) Ybus entry of each series-admittance contribution
    yl_branch: np.ndarray    # (4 n_branch,) its branch
    yl_value: np.ndarray     # (2, 4 n_branch) [G; B] of the contribution at unit strength
    va_bus: np.ndarray       # (n_va,) non-ref buses: their angles are unknowns 0..n_va-1
    vm_bus: np.ndarray       # (n_vm,) PQ buses: their |V| are unknowns n_va..n-1
    va_src: np.ndarray       # (n_bus,) bus angle = concat(x_va, [va_ref])[va_src]
    vm_src: np.ndarray       # (n_bus,) bus |V| = concat(x_vm, vm_setpoint_by_gen)[vm_src]
    jac_src: np.ndarray      # (nnz_LU,) LU entry = concat(JPva, JPvm, JQva, JQvm, [0])[jac_src]
    lu: sparse_lu.LUPlan
    perm: np.ndarray         # (n,) LU order -> unknown index (lu.perm as int32)
    iperm: np.ndarray        # (n,) its inverse
    gen_bus: np.ndarray      # (n_gen,) int32 bus of each generator
    gen_inc: np.ndarray      # (n_bus, n_gen) 0/1 bus-generator incidence
    load_inc: np.ndarray     # (n_bus, n_load) 0/1 bus-dispatchable-load incidence
    fixed_pd: np.ndarray     # (n_bus,) PD at buses that are not dispatchable loads
    fixed_qd: np.ndarray     # (n_bus,)
    slack_gen: int           # the generator that takes the slack (first one at the REF bus)
    gen_share: np.ndarray    # (n_gen,) 1 / (number of generators at the generator's bus)
    lu_eye: np.ndarray       # (nnz_LU,) the identity in the LU layout (stand-in Jacobian)

    @property
    def n(self) -> int:
        return len(self.va_bus) + len(self.vm_bus)


def plan_flow(case: CaseData) -> FlowPlan:
    """Build the static structure (numpy, once per network)."""
    nb, ref = case.n_bus, case.ref_bus
    f, t, y, bc, tap = case.br_from, case.br_to, case.br_y, case.br_b, case.br_tap
    pairs = sorted(set(zip(f, t)) | set(zip(t, f)) | {(i, i) for i in range(nb)})
    eid = {p: e for e, p in enumerate(pairs)}
    ny = len(pairs)
    y_row, y_col = (np.array(v) for v in zip(*pairs))

    fixed = np.zeros(ny, complex)
    yl_entry, yl_branch, yl_value = [], [], []
    for l in range(case.n_branch):
        ff, tt, ft, tf = eid[f[l], f[l]], eid[t[l], t[l]], eid[f[l], t[l]], eid[t[l], f[l]]
        yl_entry += [ff, tt, ft, tf]
        yl_branch += [l] * 4
        yl_value += [y[l] / abs(tap[l]) ** 2, y[l], -y[l] / np.conj(tap[l]), -y[l] / tap[l]]
        fixed[ff] += 0.5j * bc[l] / abs(tap[l]) ** 2
        fixed[tt] += 0.5j * bc[l]
    order = np.argsort(yl_entry, kind="stable")
    yl_entry, yl_branch = np.asarray(yl_entry)[order], np.asarray(yl_branch)[order]
    yl_value = np.asarray(yl_value)[order]
    for i in range(nb):
        fixed[eid[i, i]] += case.gs[i] + 1j * case.bs[i]

    va_bus = np.array([i for i in range(nb) if i != ref])
    vm_bus = case.pq_buses
    n_va, n_vm = len(va_bus), len(vm_bus)
    pos_va = -np.ones(nb, int); pos_va[va_bus] = np.arange(n_va)
    pos_vm = -np.ones(nb, int); pos_vm[vm_bus] = np.arange(n_vm)
    va_src = np.where(pos_va >= 0, pos_va, n_va)
    first_gen = {}
    for g, b in enumerate(case.gen_bus):
        first_gen.setdefault(int(b), g)     # shared bus: the first generator's setpoint rules
    vm_src = np.array([pos_vm[i] if pos_vm[i] >= 0 else n_vm + first_gen[i] for i in range(nb)])

    # Jacobian entry (row eq, col unknown) <- (kind, Ybus entry); kinds P/va, P/vm, Q/va, Q/vm.
    n = n_va + n_vm
    src = -np.ones((n, n), int)
    for e, (i, k) in enumerate(pairs):
        for kind, (r, c) in enumerate(((pos_va[i], pos_va[k]), (pos_va[i], pos_vm[k]),
                                       (pos_vm[i], pos_va[k]), (pos_vm[i], pos_vm[k]))):
            if r < 0 or c < 0:
                continue
            r += n_va if kind >= 2 else 0
            c += n_va if kind % 2 else 0
            src[r, c] = kind * ny + e
    lu = sparse_lu.plan_lu(src >= 0)
    perm = lu.perm
    iperm = np.empty(n, int); iperm[perm] = np.arange(n)
    jac_src = src[perm[lu.rows], perm[lu.cols]]
    jac_src = np.where(jac_src >= 0, jac_src, 4 * ny)

    gen_inc = np.zeros((nb, case.n_gen)); gen_inc[case.gen_bus, np.arange(case.n_gen)] = 1.0
    load_inc = np.zeros((nb, case.n_load)); load_inc[case.load_bus, np.arange(case.n_load)] = 1.0
    dispatchable = load_inc.sum(1) > 0
    i32 = lambda v: np.asarray(v, np.int32)          # index arrays: int32 gathers are cheaper
    plan = FlowPlan(
        case=case, y_row=i32(y_row), y_col=i32(y_col), y_diag=(y_row == y_col).astype(np.float32),
        y_fixed=np.stack([fixed.real, fixed.imag]).astype(np.float32),
        yl_entry=yl_entry.astype(np.int32), yl_branch=yl_branch.astype(np.int32),
        yl_value=np.stack([yl_value.real, yl_value.imag]).astype(np.float32),
        va_bus=i32(va_bus), vm_bus=i32(vm_bus), va_src=i32(va_src), vm_src=i32(vm_src),
        jac_src=i32(jac_src), lu=lu, perm=i32(perm), iperm=i32(iperm), gen_bus=i32(case.gen_bus),
        gen_inc=gen_inc.astype(np.float32), load_inc=load_inc.astype(np.float32),
        fixed_pd=np.where(dispatchable, 0.0, case.pd).astype(np.float32),
        fixed_qd=np.where(dispatchable, 0.0, case.qd).astype(np.float32),
        slack_gen=first_gen[ref], gen_share=(1.0 / gen_inc[case.gen_bus].sum(1)).astype(np.float32),
        lu_eye=(lu.rows == lu.cols).astype(np.float32),
    )
    return plan


# ---------------------------------------------------------------- kernels on (entries, B)

def ybus(plan: FlowPlan, strength):
    """(nY, B) conductances and susceptances of Ybus for (n_branch, B) line strengths."""
    k = strength[plan.yl_branch]
    ny = len(plan.y_row)
    G, Bm = (jax.ops.segment_sum(plan.yl_value[i][:, None] * k, plan.yl_entry, ny,
                                 indices_are_sorted=True) for i in (0, 1))
    return G + plan.y_fixed[0, :, None], Bm + plan.y_fixed[1, :, None]


def flat_start(plan: FlowPlan, batch: int):
    """(n, B) initial unknowns: angles at the case's reference angle, |V| = 1."""
    n_va = len(plan.va_bus)
    x = jnp.concatenate([jnp.full((n_va, batch), plan.case.va_ref, F32),
                         jnp.ones((plan.n - n_va, batch), F32)])
    return x


def bus_voltages(plan: FlowPlan, x, vm_set):
    """(n_bus, B) angle and magnitude from unknowns x (n, B) and setpoints vm_set (n_gen, B)."""
    n_va = len(plan.va_bus)
    ref = jnp.full((1, x.shape[1]), plan.case.va_ref, x.dtype)
    va = jnp.concatenate([x[:n_va], ref])[plan.va_src]
    vm = jnp.concatenate([x[n_va:], vm_set])[plan.vm_src]
    return va, vm


def trig(va):
    """(cos, sin) of bus angles (n_bus, B). Computed once per iterate and passed on: XLA would
    otherwise fuse (and so recompute) the trigonometry into every per-entry gather. Cephes-style
    float32 polynomials after reduction by pi/2 (XLA's CPU sin/cos cost ~5 ns each; these
    vectorise); error ~1e-7 for |va| < 1e4 rad."""
    k = jnp.round(va * (2.0 / np.pi))
    r = (va - k * 1.5703125) - k * 4.837512969970703125e-4 - k * 7.54978995489188216e-8
    r2 = r * r
    sin_r = r + r * r2 * (-1.6666654611e-1 + r2 * (8.3321608736e-3 + r2 * -1.9515295891e-4))
    cos_r = 1.0 - 0.5 * r2 + r2 * r2 * (4.166664568298827e-2 + r2 * (
        -1.388731625493765e-3 + r2 * 2.443315711809948e-5))
    q = jnp.mod(k, 4.0)
    swap = (q == 1.0) | (q == 3.0)
    sin = jnp.where(swap, cos_r, sin_r) * jnp.where(q >= 2.0, -1.0, 1.0)
    cos = jnp.where(swap, sin_r, cos_r) * jnp.where((q == 1.0) | (q == 2.0), -1.0, 1.0)
    return cos, sin


def trig_from(cs, va):
    """cos, sin of `va` given their values `cs` at stop_gradient(va): exact values, exact first
    derivative (enough for value_and_grad; second derivatives are not supported)."""
    d = va - jax.lax.stop_gradient(va)
    return cs[0] - cs[1] * d, cs[1] + cs[0] * d


def injections(plan: FlowPlan, vm, cs, G, Bm):
    """Bus injections P, Q (n_bus, B) and per-entry terms a, b (nY, B), a_ik + j b_ik =
    V_i conj(Y_ik V_k), from |V| (n_bus, B), cs = trig(angles) and Ybus entries (nY, B)."""
    e, f = vm * cs[0], vm * cs[1]
    ei, fi, ek, fk = e[plan.y_row], f[plan.y_row], e[plan.y_col], f[plan.y_col]
    re, im = ei * ek + fi * fk, fi * ek - ei * fk      # V_i conj(V_k)
    a = G * re + Bm * im
    b = G * im - Bm * re
    nb = vm.shape[0]
    P = jax.ops.segment_sum(a, plan.y_row, nb, indices_are_sorted=True)
    Q = jax.ops.segment_sum(b, plan.y_row, nb, indices_are_sorted=True)
    return P, Q, a, b


def jacobian(plan: FlowPlan, P, Q, a, b, vm):
    """(nnz_LU, B) Jacobian entries in the permuted, filled LU layout (polar derivatives)."""
    d = plan.y_diag[:, None]
    Pi, Qi, vk = P[plan.y_row], Q[plan.y_row], vm[plan.y_col]
    jpva = b - d * Qi
    jpvm = (a + d * Pi) / vk
    jqva = d * Pi - a
    jqvm = (b + d * Qi) / vk
    zero = jnp.zeros((1, a.shape[1]), a.dtype)
    return jnp.concatenate([jpva, jpvm, jqva, jqvm, zero])[plan.jac_src]


def residual(plan: FlowPlan, P, Q, p_spec, q_spec):
    """(n, B) mismatch in unknown order: P at non-ref buses, then Q at PQ buses."""
    return jnp.concatenate([P[plan.va_bus] - p_spec[plan.va_bus],
                            Q[plan.vm_bus] - q_spec[plan.vm_bus]])


def newton_step(plan: FlowPlan, x, cs, vm_set, G, Bm, p_spec, q_spec):
    """One Newton step from x (n, B) with cs = trig(angles of x); returns x_new, lu, jac, |F|."""
    _, vm = bus_voltages(plan, x, vm_set)
    P, Q, a, b = injections(plan, vm, cs, G, Bm)
    jac = jacobian(plan, P, Q, a, b, vm)
    r = residual(plan, P, Q, p_spec, q_spec)
    lu = sparse_lu.factor(plan.lu, jac)
    dx = sparse_lu.solve(plan.lu, lu, r[plan.perm])
    return x - dx[plan.iperm], lu, jac, _max_abs(r)


def _max_abs(r):
    m = jnp.max(jnp.abs(r), axis=0)
    return jnp.where(jnp.isfinite(m), m, jnp.inf)


# ---------------------------------------------------------------- the flow

def _implicit_step(plan: FlowPlan, x_new, r, lu, jac):
    """x_new = x* - J(x*)^-1 r(x*), already computed by the last Newton step; its derivative is
    the implicit-function one, dx = -J^-1 dr (J held constant), whose transpose, in reverse mode,
    is one transposed sparse solve (custom_linear_solve's transpose_solve)."""

    @jax.custom_jvp
    def step(x_new, r, lu, jac):
        return x_new

    @step.defjvp
    def step_jvp(primals, tangents):
        x_new, _, lu, jac = primals         # x_new, lu, jac come from stop_gradient'ed inputs
        dx = jax.lax.custom_linear_solve(
            lambda v: sparse_lu.matvec(plan.lu, jac, v), tangents[1][plan.perm],
            solve=lambda _, v: sparse_lu.solve(plan.lu, lu, v),
            transpose_solve=lambda _, v: sparse_lu.solve_transpose(plan.lu, lu, v))
        return x_new, -dx[plan.iperm]

    return step(x_new, r, lu, jac)


class Flow(NamedTuple):
    """Outcome of B flows, p.u. and rad; shapes (n_bus, B), (n_gen, B) or (B,)."""

    va: jax.Array
    vm: jax.Array
    gen_p: jax.Array         # every generator; the slack's from the flow
    gen_q: jax.Array         # every generator, the bus's Q split equally among its generators
    load_p: jax.Array        # bus active load actually consumed (dispatched + fixed), (n_bus, B)
    load_q: jax.Array
    max_mismatch: jax.Array  # (B,) max |mismatch| after the last step (failed: last iterate's)
    converged: jax.Array     # (B,) bool


def specs(plan: FlowPlan, gen_p, load_p, load_q):
    """Scheduled bus injections p_spec, q_spec and bus loads pd, qd, all (n_bus, B)."""
    pd = plan.fixed_pd[:, None] + plan.load_inc @ load_p
    qd = plan.fixed_qd[:, None] + plan.load_inc @ load_q
    return plan.gen_inc @ gen_p - pd, -qd, pd, qd


def power_flow(plan: FlowPlan, gen_p, gen_vm, load_p, load_q, strength, *,
               n_iter: int = 7, tol: float = 1e-4, gradient: str = "implicit") -> Flow:
    """B flows: gen_p, gen_vm (n_gen, B), load_p, load_q (n_load, B) consumption, strength
    (n_branch, B). gradient="implicit" (IFT, fast) or "unrolled" (backprop through Newton)."""
    batch = gen_p.shape[1]
    G, Bm = ybus(plan, strength)
    p_spec, q_spec, pd, qd = specs(plan, gen_p, load_p, load_q)
    x0 = flat_start(plan, batch)

    cs0 = trig(bus_voltages(plan, x0, gen_vm)[0])
    if gradient == "unrolled":
        def body(_, x):
            cs = trig(bus_voltages(plan, x, gen_vm)[0])
            return newton_step(plan, x, cs, gen_vm, G, Bm, p_spec, q_spec)[0]

        x = jax.lax.fori_loop(0, n_iter, body, x0)
        va, vm = bus_voltages(plan, x, gen_vm)
        cs = trig(va)
        ok = jnp.ones((batch,), bool)
        mismatch_star = jnp.zeros((batch,), F32)
    elif gradient == "implicit":
        sg = jax.lax.stop_gradient
        args = tuple(map(sg, (gen_vm, G, Bm, p_spec, q_spec)))

        def body(_, carry):  # x_{k-1}, x_k, their trig, LU and Jacobian at x_{k-1}, |F(x_{k-1})|
            _, x, _, cs = carry[:4]
            x_new, lu, jac, mism = newton_step(plan, x, cs, *args)
            return x, x_new, cs, trig(bus_voltages(plan, x_new, args[0])[0]), lu, jac, mism

        nnz = plan.lu.nnz
        zeros = jnp.zeros((nnz, batch), F32)
        init = (x0, x0, cs0, cs0, zeros, zeros, jnp.zeros((batch,), F32))
        x_star, x_new, cs_star, cs_new, lu, jac, mismatch_star = jax.lax.fori_loop(
            0, n_iter, body, init)
        ok = mismatch_star < tol            # the residual at x* = x_{n-1}, the last step's start
        keep = lambda a, b: jax.tree.map(lambda u, v: jnp.where(ok[None], u, v), a, b)
        eye = plan.lu_eye[:, None]
        x_star, x_new, cs_star, cs_new = keep((x_star, x_new, cs_star, cs_new),
                                              (x0, x0, cs0, cs0))
        lu, jac = keep((lu, jac), (eye, eye))
        _, vm_star = bus_voltages(plan, x_star, gen_vm)
        P, Q, _, _ = injections(plan, vm_star, cs_star, G, Bm)
        r = jnp.where(ok[None], residual(plan, P, Q, p_spec, q_spec), 0.0)
        x = _implicit_step(plan, x_new, r, lu, jac)
        va, vm = bus_voltages(plan, x, gen_vm)
        cs = trig_from(cs_new, va)
    else:
        raise ValueError(f"gradient must be 'implicit' or 'unrolled', not {gradient!r}")

    P, Q, _, _ = injections(plan, vm, cs, G, Bm)
    mismatch = jax.lax.stop_gradient(_max_abs(residual(plan, P, Q, p_spec, q_spec)))
    converged = ok & (mismatch < tol)
    mismatch = jnp.where(ok, mismatch, mismatch_star)   # a failed flow: its last Newton iterate's

    gb = plan.gen_bus
    gen_inj_p = P[gb] + pd[gb]                        # total generation at each gen's bus
    others = plan.gen_inc[plan.case.ref_bus] @ gen_p - gen_p[plan.slack_gen]
    slack_p = gen_inj_p[plan.slack_gen] - others      # first gen at the REF bus takes the slack
    is_slack = (np.arange(plan.case.n_gen) == plan.slack_gen)[:, None]
    gen_p_out = jnp.where(is_slack, slack_p[None], gen_p)
    gen_q_out = (Q[gb] + qd[gb]) * plan.gen_share[:, None]
    return Flow(va, vm, gen_p_out, gen_q_out, pd, qd, mismatch, converged)
