"""Each equation checked against numbers worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixflow.model import equations as eq
from mixflow.model.travel_times import route_travel_times


def test_sending_eq1_2():
    # V_f = 20 m/s, K = 0.05 veh/m -> 1.0 veh/s, below C = 1.5
    assert eq.ctm_sending(0.05, 20.0, 1.5) == pytest.approx(1.0)
    # K = 0.1 -> 2.0 veh/s, capped at C
    assert eq.ctm_sending(0.1, 20.0, 1.5) == pytest.approx(1.5)


def test_receiving_eq3_4():
    # w = 5 m/s, K_j = 0.2, K = 0.15 -> 0.25 veh/s; K = 0 -> 1.0 capped at C = 0.8
    assert eq.ctm_receiving(0.15, 5.0, 0.2, 0.8) == pytest.approx(0.25)
    assert eq.ctm_receiving(0.0, 5.0, 0.2, 0.8) == pytest.approx(0.8)


def test_merge_capacity_eq12():
    cb, kcb, kj, lam = 1.2, 0.05, 0.25, 0.3
    assert eq.merge_capacity(0.04, cb, kcb, kj, lam) == pytest.approx(cb)  # below K_cb: C_b
    # K = 0.15: 1.2 * (1 - 0.3 * 0.1 / 0.2) = 1.2 * 0.85 = 1.02
    assert eq.merge_capacity(0.15, cb, kcb, kj, lam) == pytest.approx(1.02)
    assert eq.merge_capacity(kj, cb, kcb, kj, lam) == pytest.approx(cb * (1 - lam))


def test_cell_speed_eq11_sign_corrected():
    vf, w, kj = 20.0, 5.0, 0.2
    assert eq.cell_speed(0.0, vf, w, kj) == vf
    assert eq.cell_speed(0.02, vf, w, kj) == vf  # free flow
    # K = 0.1: 5 * 0.1 / 0.1 = 5 m/s (positive: the printed eq. 11 would give -5)
    assert eq.cell_speed(0.1, vf, w, kj) == pytest.approx(5.0)
    assert eq.cell_travel_time(500.0, 0.1, vf, w, kj) == pytest.approx(100.0)


def test_mfd_speed_eq13_and_production():
    v = eq.mfd_speed(4650.0, 9.0, 4650.0, 1.286, 1.0)
    assert v == pytest.approx(9.0 * math.exp(-1.286))
    assert eq.mfd_speed(2000.0, 9.0, 1000.0, 0.5, 2.0) == pytest.approx(9.0 * math.exp(-0.5 * 4.0))
    # production peaks at n_cr / xi when gamma = 1 (paper-notes item 16: ~3616 veh)
    n = np.linspace(100, 13000, 20000)
    p = eq.mfd_production(n, 9.0, 4650.0, 1.286, 1.0)
    assert n[np.argmax(p)] == pytest.approx(4650 / 1.286, rel=1e-3)


def test_trapezoid_speed_by_hand_and_the_kernels_own():
    from types import SimpleNamespace

    from mixflow.model.kernel import _v_trap

    vf, ncr, n2, njam = 10.0, 100.0, 300.0, 500.0
    # free flow below n_cr, v_f n_cr / n on the flat top, times (n_jam - n) / (n_jam - n_2) past n_2, jammed at n_jam
    cases = [(0.0, 10.0), (50.0, 10.0), (100.0, 10.0), (200.0, 5.0), (300.0, 1000.0 / 300.0), (400.0, 1.25)]
    for n, v in cases:
        assert eq.trapezoid_speed(n, vf, ncr, n2, njam) == pytest.approx(v, rel=1e-12)
        assert _v_trap(n, vf, ncr, n2, njam) == pytest.approx(v, rel=1e-12)
    for n in (500.0, 800.0):  # production 0: the jam speed, a finite, very long time
        assert eq.trapezoid_speed(n, vf, ncr, n2, njam) == _v_trap(n, vf, ncr, n2, njam) == eq.MIN_SPEED
    n = np.linspace(0.0, 490.0, 50)
    p = n * eq.trapezoid_speed(n, vf, ncr, n2, njam)
    np.testing.assert_allclose(p, np.minimum.reduce([vf * n, np.full_like(n, vf * ncr), vf * ncr * (njam - n) / 200.0]))
    # a region of each shape side by side; the production peak's largest accumulation for each
    A = SimpleNamespace(r_vf=np.array([9.0, vf]), r_ncr=np.array([4650.0, ncr]), r_xi=np.array([1.286, 0.0]),
                        r_gamma=np.array([1.0, 1.0]), r_trap=np.array([0.0, 1.0]), r_n2=np.array([0.0, n2]),
                        r_njam=np.array([0.0, njam]))  # fmt: skip
    v = eq.region_speeds(np.array([[4650.0, 400.0]]), A)
    np.testing.assert_allclose(v, [[9.0 * math.exp(-1.286), 1.25]])
    np.testing.assert_allclose(eq.peak_accumulation(A), [4650.0 / 1.286, n2])


def test_leg_outflow_eq14():
    # n^y = 300 of n = 1000, v = 5 m/s, ATL = 1500 m: (0.3)(5000)/1500 = 1.0 veh/s
    n_total, ny = 1000.0, 300.0
    P = n_total * 5.0
    assert ny / n_total * P / 1500.0 == pytest.approx(eq.leg_outflow_demand(ny, 5.0, 1500.0))
    assert eq.leg_outflow_demand(ny, 5.0, 1500.0) == pytest.approx(1.0)


def test_region_receiving_eq19():
    assert eq.region_receiving(3250.0, 4.0, 13000.0) == pytest.approx(3.0)
    assert eq.region_receiving(13000.0, 4.0, 13000.0) == 0.0
    assert eq.region_receiving(14000.0, 4.0, 13000.0) == 0.0  # never negative


def test_logit_eq32_and_compliance_eq33():
    # T = 600 s and 720 s, mu = 1/min = 1/60 per s: p1 = 1 / (1 + e^-2)
    th = eq.logit_shares(np.array([600.0, 720.0]), 1 / 60)
    assert th[0] == pytest.approx(1 / (1 + math.exp(-2.0)))
    assert th.sum() == pytest.approx(1.0)
    # three alternatives
    th3 = eq.logit_shares(np.array([0.0, 60.0, 120.0]), 1 / 60)
    z = np.exp([0.0, -1.0, -2.0])
    np.testing.assert_allclose(th3, z / z.sum())
    # eq. (33): 0.7 + 0.5 (0.2 - 0.7) = 0.45
    assert eq.compliance(0.7, 0.2, 0.5) == pytest.approx(0.45)


def test_stick_breaking():
    np.testing.assert_allclose(eq.stick_breaking(np.array([0.3])), [0.3, 0.7])
    np.testing.assert_allclose(eq.stick_breaking(np.array([0.5, 0.5])), [0.5, 0.25, 0.25])
    np.testing.assert_allclose(eq.stick_breaking(np.array([1.0, 0.4])), [1.0, 0.0, 0.0])


def test_route_travel_times_eqs_21_to_31(paper_spec):
    """Paper network, uniform state: each route's time from its legs, by hand."""
    spec = paper_spec
    A = spec.arrays
    nr = np.array([[4650.0, 2000.0]])
    kcell = 0.03  # veh/m: free flow on the mainline (V = 80 km/h)
    Ktot = np.full((1, len(A.g_exp)), kcell)
    Kon = np.full((1, len(A.o_exp)), 0.0)
    Koff = np.full((1, len(A.f_exp)), 0.0)
    T = route_travel_times(spec, nr, Ktot, Kon, Koff)[0]
    v1 = 9 * math.exp(-1.286)
    v2 = 9 * math.exp(-1.286 * 2000 / 4650)
    tl = spec.scenario.regions[0].trip_lengths_m
    cell = 500 / (80 / 3.6)
    ramp = 500 / (40 / 3.6)
    label = {r.label: i for i, r in enumerate(spec.routes)}
    # (25) y_ii
    assert T[label["SR1"]] == pytest.approx(tl.interior_interior / v1)
    # (26) y_ij: ATT(i, boundary) + ATT(boundary, j)
    assert T[label["SR1->SR2"]] == pytest.approx(tl.interior_boundary / v1 + tl.boundary_interior / v2)
    # (27) + the final leg: on-ramp at cell 7, off-ramp at cell 11 -> cells 7..11 (5 cells)
    exp27 = tl.interior_onramp / v1 + ramp + 5 * cell + ramp + tl.offramp_interior / v2
    assert T[label["SR1->E12->SR2"]] == pytest.approx(exp27)
    # (28): cells 7..17 (11 cells)
    assert T[label["SR1->E12"]] == pytest.approx(tl.interior_onramp / v1 + ramp + 11 * cell)
    # (29): boundary, then SR2's on-ramp at cell 15: cells 15..17
    exp29 = tl.interior_boundary / v1 + tl.boundary_onramp / v2 + ramp + 3 * cell
    assert T[label["SR1->SR2->E12"]] == pytest.approx(exp29)
    # (30) + final leg: cells 1..11, off-ramp, SR2 leg
    assert T[label["E12->SR2"]] == pytest.approx(11 * cell + ramp + tl.offramp_interior / v2)
    # (31): cells 1..3, off-ramp, SR1 (off-ramp -> boundary), SR2 (boundary -> interior)
    exp31 = 3 * cell + ramp + tl.offramp_boundary / v1 + tl.boundary_interior / v2
    assert T[label["E12->SR1->SR2"]] == pytest.approx(exp31)
