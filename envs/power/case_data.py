"""MATPOWER network data (via PYPOWER) as plain numpy arrays in per unit, buses re-indexed 0-based.

Why: the single source of the network numbers (no hand-typed tables); everything downstream
(Ybus, power flow, limits, costs) reads this frozen record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# MATPOWER column indices (idx_bus, idx_gen, idx_brch, idx_cost).
BUS_I, BUS_TYPE, PD, QD, GS, BS, VM, VA, VMAX, VMIN = 0, 1, 2, 3, 4, 5, 7, 8, 11, 12
GEN_BUS, PG, QG, QMAX, QMIN, VG, GEN_STATUS, PMAX, PMIN = 0, 1, 2, 3, 4, 5, 7, 8, 9
F_BUS, T_BUS, BR_R, BR_X, BR_B, TAP, SHIFT, BR_STATUS = 0, 1, 2, 3, 4, 8, 9, 10
MODEL, NCOST, COST = 0, 3, 4
REF, PV, PQ = 3, 2, 1

SOURCE = "MATPOWER via PYPOWER 5.1.21"
CASES = ("case14", "case57")


@dataclass(frozen=True)
class CaseData:
    """One network in per unit. Shapes: (n_bus,), (n_gen,), (n_branch,), (n_load,)."""

    name: str
    base_mva: float
    bus_ids: np.ndarray          # (n_bus,) int, the case's 1-based bus numbers
    bus_type: np.ndarray         # (n_bus,) int, 1 PQ / 2 PV / 3 REF
    pd: np.ndarray               # (n_bus,) fixed active load, p.u.
    qd: np.ndarray               # (n_bus,) fixed reactive load, p.u.
    gs: np.ndarray               # (n_bus,) shunt conductance, p.u.
    bs: np.ndarray               # (n_bus,) shunt susceptance, p.u.
    vmin: np.ndarray             # (n_bus,)
    vmax: np.ndarray             # (n_bus,)
    va_ref: float                # angle of the reference bus, rad (the case's VA)
    gen_bus: np.ndarray          # (n_gen,) 0-based bus index
    gen_pg: np.ndarray           # (n_gen,) the case's own P schedule, p.u.
    gen_vg: np.ndarray           # (n_gen,) the case's voltage setpoints, p.u.
    gen_pmin: np.ndarray         # (n_gen,)
    gen_pmax: np.ndarray
    gen_qmin: np.ndarray
    gen_qmax: np.ndarray
    cost_c2: np.ndarray          # (n_gen,) coefficient of P_pu^2 (NOT rescaled: research code)
    cost_c1: np.ndarray          # (n_gen,) coefficient of P_pu (= MATPOWER c1 / baseMVA)
    cost_c0: np.ndarray          # (n_gen,) constant term (zero in case14/case57; excluded from J)
    br_from: np.ndarray          # (n_branch,) 0-based
    br_to: np.ndarray            # (n_branch,)
    br_y: np.ndarray             # (n_branch,) complex series admittance 1/(R + jX)
    br_b: np.ndarray             # (n_branch,) total line charging susceptance
    br_tap: np.ndarray           # (n_branch,) complex tap tap*exp(j shift), tap 0 -> 1
    load_bus: np.ndarray         # (n_load,) 0-based buses with PD != 0 and QD != 0, bus order
    load_p_min: np.ndarray       # (n_load,) consumption range [min(.7 PD, PD), max(...)], p.u.
    load_p_max: np.ndarray
    load_q_min: np.ndarray
    load_q_max: np.ndarray

    @property
    def n_bus(self) -> int:
        return len(self.bus_ids)

    @property
    def n_gen(self) -> int:
        return len(self.gen_bus)

    @property
    def n_branch(self) -> int:
        return len(self.br_from)

    @property
    def n_load(self) -> int:
        return len(self.load_bus)

    @property
    def ref_bus(self) -> int:
        return int(np.flatnonzero(self.bus_type == REF)[0])

    @property
    def pv_buses(self) -> np.ndarray:
        return np.flatnonzero(self.bus_type == PV)

    @property
    def pq_buses(self) -> np.ndarray:
        return np.flatnonzero(self.bus_type == PQ)


def _ppc(case: str) -> dict:
    from pypower import api
    if case not in CASES:
        raise ValueError(f"unknown power case {case!r}; known cases: {', '.join(CASES)}")
    return getattr(api, case)()


def load_case(case: str, load_dispatchability: float = 0.3) -> CaseData:
    """Read `case` from PYPOWER and convert it to per unit with 0-based buses in case order."""
    ppc = _ppc(case)
    base = float(ppc["baseMVA"])
    bus, gen, br, gc = (np.asarray(ppc[k], dtype=np.float64)
                        for k in ("bus", "gen", "branch", "gencost"))
    ids = bus[:, BUS_I].astype(int)
    index = {b: i for i, b in enumerate(ids)}
    if np.any(gen[:, GEN_STATUS] <= 0) or np.any(br[:, BR_STATUS] <= 0):
        raise NotImplementedError(f"{case}: out-of-service generators or branches")
    btype = bus[:, BUS_TYPE].astype(int)
    if np.sum(btype == REF) != 1 or np.any(btype == 4):
        raise NotImplementedError(f"{case}: expected exactly one REF bus and no isolated buses")
    gbus = np.array([index[int(b)] for b in gen[:, GEN_BUS]])
    if not np.array_equal(np.unique(gbus), np.flatnonzero(btype >= PV)):
        raise NotImplementedError(f"{case}: PV/REF buses and generator buses differ")

    # Polynomial costs up to quadratic; coefficients listed highest order first.
    if np.any(gc[:, MODEL] != 2) or np.any(gc[:, NCOST] > 3):
        raise NotImplementedError(f"{case}: only polynomial costs up to quadratic are supported")
    coeffs = np.zeros((len(gen), 3))
    for g, row in enumerate(gc):
        n = int(row[NCOST])
        coeffs[g, 3 - n:] = row[COST:COST + n]

    tap = np.where(br[:, TAP] == 0.0, 1.0, br[:, TAP]) * np.exp(1j * np.deg2rad(br[:, SHIFT]))

    pd, qd = bus[:, PD] / base, bus[:, QD] / base
    load_bus = np.flatnonzero((pd != 0.0) & (qd != 0.0))
    keep = 1.0 - load_dispatchability
    plo, phi = np.sort(np.stack([keep * pd[load_bus], pd[load_bus]]), axis=0)
    qlo, qhi = np.sort(np.stack([keep * qd[load_bus], qd[load_bus]]), axis=0)

    return CaseData(
        name=case, base_mva=base, bus_ids=ids, bus_type=btype, pd=pd, qd=qd,
        gs=bus[:, GS] / base, bs=bus[:, BS] / base, vmin=bus[:, VMIN], vmax=bus[:, VMAX],
        va_ref=float(np.deg2rad(bus[btype == REF, VA][0])),
        gen_bus=gbus, gen_pg=gen[:, PG] / base, gen_vg=gen[:, VG],
        gen_pmin=gen[:, PMIN] / base, gen_pmax=gen[:, PMAX] / base,
        gen_qmin=gen[:, QMIN] / base, gen_qmax=gen[:, QMAX] / base,
        cost_c2=coeffs[:, 0], cost_c1=coeffs[:, 1] / base, cost_c0=coeffs[:, 2],
        br_from=np.array([index[int(b)] for b in br[:, F_BUS]]),
        br_to=np.array([index[int(b)] for b in br[:, T_BUS]]),
        br_y=1.0 / (br[:, BR_R] + 1j * br[:, BR_X]), br_b=br[:, BR_B], br_tap=tap,
        load_bus=load_bus, load_p_min=plo, load_p_max=phi, load_q_min=qlo, load_q_max=qhi,
    )


def scaled_ppc(case: str, line_strength=None) -> dict:
    """The PYPOWER case with each branch's series impedance divided by its strength (for
    reference solvers: admittance y * k  <=>  R, X / k, charging BR_B untouched)."""
    ppc = _ppc(case)
    if line_strength is not None:
        k = np.asarray(line_strength, dtype=np.float64)
        ppc["branch"][:, BR_R] /= k
        ppc["branch"][:, BR_X] /= k
    return ppc
