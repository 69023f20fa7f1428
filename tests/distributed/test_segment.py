"""The control segment's fit over all agents' rows (``exchange.input_spline``)."""

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

from ntgpy.distributed.exchange import SPLINE_CHUNK, input_spline
from ntgpy.trajectory import CubicSplineFit


@pytest.mark.parametrize("rows", [1, 7, SPLINE_CHUNK, SPLINE_CHUNK + 1, 300, 1000])
def test_input_spline_is_make_interp_spline_bit_for_bit(rows):
    # tolerance 0: the chunked, factored fit is the same LAPACK arithmetic per right-hand
    # side as scipy's dgbsv, so the plant's controls (and every figure) cannot move
    rng = np.random.default_rng(rows)
    tau = np.union1d(np.linspace(0.0, 6.0, 601), rng.uniform(0.0, 6.0, 20))
    time = 0.15 * 7 + tau
    U = rng.normal(size=(rows, time.size))
    ref = make_interp_spline(time, U, k=3, axis=1)
    got = input_spline(time, U)
    assert np.array_equal(got.t, ref.t) and got.k == ref.k
    assert np.array_equal(got.c, ref.c)
    t = np.concatenate([time[:50], rng.uniform(time[0], time[0] + 0.15, 64)])
    assert np.array_equal(got(t), ref(t))


def test_input_spline_on_a_short_grid():
    time = np.array([0.0, 0.5, 1.0, 2.0, 3.0])
    U = np.arange(5.0 * 200).reshape(200, 5)
    assert np.array_equal(input_spline(time, U).c, make_interp_spline(time, U, k=3, axis=1).c)


def test_rows_fitted_apart_are_the_rows_fitted_together():
    # a block's rows fitted as its reply arrives, into its columns of one coefficient array
    # (BlockDriver), against the one fit of all rows: tolerance 0 (the same arithmetic)
    rng = np.random.default_rng(3)
    time = 0.45 + np.union1d(np.linspace(0.0, 6.0, 601), [5.85])
    U = rng.normal(size=(301, time.size))
    fit = CubicSplineFit(time)
    c = np.empty((time.size, 301))
    for a, b in ((150, 301), (0, 150)):  # in either order
        part = input_spline(time, U[a:b], fit, c[:, a:b])
        assert np.shares_memory(part.c, c)
    ref = make_interp_spline(time, U, k=3, axis=1)
    assert np.array_equal(c, ref.c)


def test_engine_segment_is_the_plans_fit_and_none_after_a_failed_block():
    # the control segment assembled from the blocks' rows (each fitted as its reply came) is
    # the fit of all the plans' inputs, tolerance 0; a block without new plans leaves the
    # controller to fit them all again (segment_spline None)
    from ntgpy.distributed import DistributedOptions, LocalBlocks
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models import oscillator_chain as oc

    class Flaky(LocalBlocks):
        fail = False

        def step(self, requests, timeout=None):
            out = super().step(requests, timeout)
            if self.fail:
                out[-1] = RuntimeError("injected")
            return out

    s = oc.ChainSetup(7)
    eng = Flaky(3)
    ctrl = cr.distributed_rhc(s, options=DistributedOptions(solver="sqp"), executor=eng)
    z = s.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))
    t = oc.PAPER_CHAIN.delta
    z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
    dec = ctrl.update(t, z)
    time, spl = ctrl._driver.segment_spline
    plans = dec.memo[1][0]
    ref = make_interp_spline(plans[0].time, np.vstack([p.u for p in plans]), k=3, axis=1)
    assert np.array_equal(time, plans[0].time) and np.array_equal(spl.c, ref.c)
    assert dec.control.open_loop is spl
    ctrl.accept(dec)
    eng.fail = True
    z = np.concatenate([p.states(2 * t)[:, 0] for p in ctrl.plans])
    dec = ctrl.update(2 * t, z)
    assert dec.record.fallback and ctrl._driver.segment_spline is None
