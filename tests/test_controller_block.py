"""CompiledStep's block: par, state and the output as views of the one array its packed entry takes.

``CompiledStep.run`` hands the block to ``kernels.PACKED[name]`` (7 arguments); ``Controller.step`` and the
fallback for odd inputs call ``kernels.STEPS[name]`` on the views (9 arguments). Bit-for-bit equality of the
two paths is tests/test_kernels.py's; here, that they share the same memory and that the warm-up through the
packed entry stays harmless.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.control import State, make_controller
from companion.control.kernels import STATE_SIZE, pack_block
from companion.model.jit import HAVE_NUMBA

needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed: only the readable path exists")


class _Ref:
    def __init__(self, xi_d, xi_d_dot):
        self.xi_d = np.asarray(xi_d, dtype=float)
        self.xi_d_dot = np.asarray(xi_d_dot, dtype=float)


def _inputs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for k in range(n):
        q = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 0.5, 4)])
        yield State(q, rng.normal(0, 0.3, 7), 0.01 * (k + 1)), _Ref(rng.normal(0, 1, 3), rng.normal(0, 0.3, 3))


def test_pack_block_lays_out_header_par_state_and_output():
    par = np.arange(5.0) + 1.0
    block = pack_block(par, 9)
    assert block.shape == (2 + 5 + STATE_SIZE + 9,)
    assert block[0] == 5 and block[1] == STATE_SIZE
    assert np.array_equal(block[2:7], par) and not block[7:].any()
    par[0] = 42.0  # copied in
    assert block[2] == 1.0


@needs_numba
@pytest.mark.parametrize("name", ["kinematic", "inverse_dynamics", "smc", "lsmc"])
def test_par_state_and_buf_are_views_of_the_block_the_run_reads(name):
    ctl = make_controller(name)
    cs = ctl._compiled
    assert cs is not None
    for view in (cs.par, cs.state, cs.buf):
        assert np.shares_memory(view, cs.block)
    n = cs.par.size
    assert cs.block[0] == n and cs.block[1] == STATE_SIZE and cs.buf.size == cs.size
    # a change of a parameter through the view is what the packed entry computes with
    twin = make_controller(name)
    tc = twin._compiled
    assert tc is not None
    k_lim = cs.par.size - 1  # the last parameter of the compensator, whatever it is
    cs.par[k_lim] = cs.par[k_lim] * 3.0 + 1.0
    tc.par[k_lim] = cs.par[k_lim]
    for s, r in _inputs(50, seed=7):
        got = ctl.run(s.q, s.mu, s.t, r, 0.01).copy()
        want = twin.step(s, r, 0.01).mu_ref
        assert np.array_equal(got, want)
    # and the step's state is the block's: a reset through the view zeroes what run keeps
    ctl.reset()
    assert not cs.block[2 + n : 2 + n + STATE_SIZE].any()


@needs_numba
def test_warm_skips_quietly_when_the_packed_entry_refuses_and_changes_nothing():
    ctl = make_controller("lsmc")
    cs = ctl._compiled
    assert cs is not None
    s, r = next(_inputs(1, seed=3))
    ctl.run(s.q, s.mu, s.t, r, 0.01)
    block = cs.block.copy()

    def refuse(*args):
        raise TypeError("not compiled for these types")

    cs._packed = refuse
    ctl.warm()  # no exception: a warm-up is optional
    assert np.array_equal(cs.block, block)
    with pytest.raises(RuntimeError):
        ctl.output()  # never a warm-up's (or a skipped warm-up's) numbers as a cycle's output
