"""Seed 2's acceptance, in process (the same core objects the nodes run): the SCBF
supervisor keeps h_min ≥ 0 where the same head trajectory drives it below zero
without the QP, the main task is not perturbed, the tank and the gains stay valid."""
from __future__ import annotations

import numpy as np
import pytest

from robot_impedance import seed2

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope='module')
def traces():
    return {v: seed2.run_inprocess(v) for v in seed2.VARIANTS}


def test_supervisor_keeps_the_barrier_nonnegative_and_does_work(traces):
    c = seed2.checks(traces, traces['ns_qp']['delta'])
    assert c['h_min_with_qp_nonnegative_every_tick'], c
    assert c['h_min_without_qp_goes_negative'], c      # the supervisor is shown to do work
    m = seed2.metrics(traces['ns_qp'])
    assert m['constraint_active_interval_s'] is not None and m['active_ticks'] > 100
    assert not m['shutdown']


def test_main_task_unperturbed_and_passivity_kept(traces):
    c = seed2.checks(traces, traces['ns_qp']['delta'])
    assert c['pose_error_difference_max_mm'] < 1.0, c
    assert c['pose_error_difference_max_rad'] < 0.01, c
    assert c['tank_never_below_delta'] and c['gains_positive_always'], c
    assert c['both_ns_variants_below_no_ns_at_end'], c
    # The QP varied the gains: stiffness lowered and/or damping raised while active.
    qp = traces['ns_qp']
    assert qp['k_n'].min() < 10.0 - 1.0 or qp['d_n'].max() > 4.0 + 1.0
