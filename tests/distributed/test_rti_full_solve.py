"""A real-time iteration step that is not accepted is converged fully (issue 14, deliverable 2).

The chain of 10 started from its first plans, without the paper's initial solve (as
``bench/distributed_engine.py`` runs it): the one-step results of updates 1-2 have KKT
residuals of ~0.03-0.08, above ``rti_kkt_threshold`` = 1e-2. Before the full-solve retry
those agents fell back (4 at each of updates 1 and 2); now they converge.
"""

import numpy as np

from ntgpy.distributed import DistributedOptions, LocalBlocks
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc

RTI = DistributedOptions(solver="sqp", solver_options={"fixed_iterations": 1})
NOT_ACCEPTED = "real-time iteration not accepted"


def _drive(executor=None, n_updates=3, options=RTI):
    setup = oc.ChainSetup(10)
    ctrl = cr.distributed_rhc(setup, options=options, executor=executor)
    z = setup.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))
    recs, states = [], []
    for k in range(1, n_updates + 1):
        t = k * setup.delta
        z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
        dec = ctrl.update(t, z)
        ctrl.accept(dec)
        recs.append(dec.record.agents)
        states.append(z)
    return recs, np.array(states)


def test_rejected_real_time_steps_converge_instead_of_falling_back():
    recs, _ = _drive()
    flat = [r for rs in recs for r in rs]
    assert not any(r.fallback for r in flat)
    retried = [r for r in flat if NOT_ACCEPTED in r.message]
    assert retried, "no one-step result was above rti_kkt_threshold: the test lost its case"
    # the full solve's record counts the real-time step too
    assert all(r.iterations > 1 and r.success for r in retried)
    # steps below the threshold are still taken as they are (one iteration)
    assert any(r.iterations == 1 and "KKT residual" in r.message for r in flat)


def test_retry_identical_across_executors():
    # tolerance 0: the blocks run the same per-agent code on the same inputs
    _, one = _drive()
    _, blocks = _drive(executor=LocalBlocks(2))
    np.testing.assert_array_equal(blocks, one)

