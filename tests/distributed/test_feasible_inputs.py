"""The feasible pair's previous inputs (``update._input_values``): the controller's control
segment spline passed through instead of a second fit of the same samples."""

import numpy as np
import pytest

import ntgpy.distributed.algorithm as algorithm
from ntgpy.distributed import DistributedOptions
from ntgpy.distributed.batch import TrajectoryStack
from ntgpy.distributed.exchange import input_spline
from ntgpy.distributed.executors import LocalProblemCache
from ntgpy.distributed.update import _input_values
from ntgpy.trajectory import SampledTrajectory


def _stack(rows, seed):
    rng = np.random.default_rng(seed)
    tau = np.union1d(np.linspace(0.0, 6.0, 601), [5.85])
    plans = {i: SampledTrajectory(0.45, tau, rng.normal(size=(2, tau.size)),
                                  rng.normal(size=(2, tau.size)),
                                  rng.normal(size=(1, tau.size))) for i in range(rows)}
    return TrajectoryStack.of(plans)


@pytest.mark.parametrize("rows", [3, 300])
def test_passed_spline_gives_the_fit_bit_for_bit(rows):
    # tolerance 0: input_spline is make_interp_spline's arithmetic (test_segment.py), so the
    # feasible pair (eq. (7)'s ū) cannot move; the grids split at tg and tm as in _feasible
    prev = _stack(rows, rows)
    tg = 0.6 + prev.tau
    tm = 0.5 * (tg[:-1] + tg[1:])
    heads = (tg <= prev.t_end + 1e-9, tm <= prev.t_end + 1e-9)
    cache = LocalProblemCache()
    ref = [_input_values(prev, tg, tm, heads, cache) for _ in range(2)]  # scipy's, factored
    assert all(np.array_equal(a, b) for a, b in zip(*ref))
    got = _input_values(prev, tg, tm, heads, cache, input_spline(prev.time, prev.u))
    assert all(np.array_equal(a, b) and a.flags.c_contiguous for a, b in zip(got, ref[0]))
    assert not got[0][:, ~heads[0]].any() and not got[1][:, ~heads[1]].any()
    # a spline of other rows or on another grid is not used (fitted again)
    for bad in (input_spline(prev.time, prev.u[:-1]), input_spline(prev.time + 0.15, prev.u)):
        got = _input_values(prev, tg, tm, heads, cache, bad)
        assert all(np.array_equal(a, b) for a, b in zip(got, ref[0]))


def test_controller_passes_its_segment_and_the_step_is_unchanged(monkeypatch):
    # the in-process controller hands agents_step the last segment's spline of the plans it
    # steps from; the outputs (plans, records, multipliers) are those of the step fitting
    # them itself, tolerance 0
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models import oscillator_chain as oc

    seen = []
    orig = algorithm.agents_step

    def spy(*a, **k):
        seen.append(k.get("input_fit"))
        return orig(*a, **k)

    monkeypatch.setattr(algorithm, "agents_step", spy)
    s = oc.ChainSetup(7)
    ctrl = cr.distributed_rhc(s, options=DistributedOptions(
        solver="sqp", solver_options={"fixed_iterations": 1}))
    z = s.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))
    for k in (1, 2):
        t = k * oc.PAPER_CHAIN.delta
        z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans]) + 1e-3 * k
        dec = ctrl.update(t, z)
        assert seen[-1] is not None and seen[-1] is ctrl._input_fit[1]
        fit, ctrl._input_fit = ctrl._input_fit, None
        ref = ctrl.update(t, z)
        assert seen[-1] is None
        ctrl._input_fit = fit
        for (p, m), (q, n) in zip(zip(*dec.memo[1]), zip(*ref.memo[1])):
            for a in ("x", "xdot", "u", "coefs"):
                assert np.array_equal(getattr(p, a), getattr(q, a))
            assert (m is None) == (n is None) and (m is None or np.array_equal(m, n))
        for r, s_ in zip(dec.record.agents, ref.record.agents):
            assert (r.cost, r.iterations, r.status, r.feasible_violation) == \
                (s_.cost, s_.iterations, s_.status, s_.feasible_violation) or \
                np.isnan(r.cost) and np.isnan(s_.cost)
        ctrl.accept(dec)


def test_block_passes_its_own_fit_and_the_run_is_unchanged(tmp_path, monkeypatch):
    # a block that fitted its reply's inputs (SharedReplyBlock over the direct channel) hands
    # that spline to its next step once the reply is committed; the run is the plain blocks'
    # run, tolerance 0
    import ntgpy.distributed.engine as engine
    from ntgpy.distributed import LocalBlocks
    from ntgpy.distributed.shared_reply import ReplyMapping, SharedReplyBlock, read_shared_reply
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models import oscillator_chain as oc

    class FittingBlocks(LocalBlocks):
        def open(self, specs):
            self.blocks, self.maps = [], []
            for b, spec in enumerate(specs):
                path = str(tmp_path / f"b{b}")
                with open(path, "wb") as f:
                    f.write(b"token")
                self.blocks.append(SharedReplyBlock(spec, path, b"token"))
                self.maps.append(ReplyMapping(path))

        def step(self, requests, timeout=None):
            out = []
            for blk, m, req in zip(self.blocks, self.maps, requests):
                rep = blk._reply(req, True)
                blk._fit(rep)
                out.append(read_shared_reply(m, rep))
            return out

    seen = []
    orig = engine.agents_step

    def spy(*a):
        seen.append(a[6] if len(a) > 6 else None)
        return orig(*a)

    monkeypatch.setattr(engine, "agents_step", spy)
    s = oc.ChainSetup(5)
    opts = DistributedOptions(solver="sqp")
    ref = cr.run_distributed(s, n_updates=4, options=opts, executor=LocalBlocks(2))
    assert not any(f is not None for f in seen)
    seen.clear()
    got = cr.run_distributed(s, n_updates=4, options=opts, executor=FittingBlocks(2))
    assert got.n_fallbacks == ref.n_fallbacks == 0
    assert sum(f is not None for f in seen) >= 4  # two blocks, from the second solve on
    np.testing.assert_array_equal(got.states, ref.states)
    np.testing.assert_array_equal(got.inputs, ref.inputs)
