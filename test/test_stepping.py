"""The stepping integrator and the element-law protocol: compiled loop against its NumPy twin,
a law kernel against its reference, the adapter of first-protocol laws."""
import numpy as np
import pytest

from mkm_ros.model import jit
from mkm_ros.model.chain import PAPER_C_OPT, PAPER_K_OPT, mkm7
from mkm_ros.model.laws import compile_law
from mkm_ros.model.simulate import Scenario, simulate, simulate_stepping

H_S = 2.5e-4


def plastic_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Elasto-plastic unloading (the diagnosis' law, ported): state = [dmax, ku, limit]."""
    e = delta.shape[1]
    dmax = np.maximum(state[:, :e], delta)
    state[:, :e] = dmax
    spring = k * dmax - state[:, e:2 * e] * (dmax - delta)
    damper = c * ddelta
    total = np.where(spring > 0.0, np.maximum(spring + damper, 0.0), 0.0)
    soft = np.where((total > 0.0) & (delta < dmax), state[:, 2 * e:], 1.0)
    element_out += (total - k * delta - damper) / soft


class Plastic:
    """The ported law: ku = r·k, the added unloading stiffness limited for the substep."""

    n_params = 1
    force = staticmethod(plastic_force)
    kernel = staticmethod(compile_law(plastic_force))

    def __init__(self, reduced_mass_kg):
        self.red = reduced_mass_kg

    def init_state(self, k, c, params):
        r = params[:, :1]
        limit = np.maximum(1.0, np.abs((r - 1.0) * k) * (H_S ** 2 / self.red) / 4.0)
        return np.hstack([np.zeros_like(k), r * k, limit])


class LegacyPlastic:
    """The same law in the first protocol (dict state, returns the force)."""

    n_params = 1

    def __init__(self, reduced_mass_kg):
        self.red = reduced_mass_kg

    def init_state(self, n_sets, n_elements):
        return {'dmax': np.zeros((n_sets, n_elements))}

    def extra_force(self, delta, ddelta, k, c, params, state):
        if 'ku' not in state:
            r = params[:, :1]
            state['ku'] = r * k
            state['limit'] = np.maximum(1.0, np.abs((r - 1.0) * k) * (H_S ** 2 / self.red) / 4.0)
        dmax = np.maximum(state['dmax'], delta, out=state['dmax'])
        spring = k * dmax - state['ku'] * (dmax - delta)
        damper = c * ddelta
        total = np.where(spring > 0.0, np.maximum(spring + damper, 0.0), 0.0)
        soft = np.where((total > 0.0) & (delta < dmax), state['limit'], 1.0)
        return (total - k * delta - damper) / soft


def _case(rows=6):
    chain = mkm7().scaled_to(1719.0)
    m = chain.m
    red = m[:-1] * m[1:] / (m[:-1] + m[1:])
    rng = np.random.default_rng(5)
    k = 10 ** rng.uniform(5.5, 6.5, (rows, 6))
    c = 10 ** rng.uniform(3.5, 4.5, (rows, 6))
    r = 10 ** rng.uniform(0, 1.5, (rows, 1))
    sc = Scenario(kind='barrier', duration_s=0.15, v0_mps=15.86, substeps=4)
    return chain, red, k, c, r, sc


@pytest.fixture
def numpy_path():
    before = jit.use_compiled(False)
    yield
    jit.use_compiled(before)


def test_law_kernel_gives_the_reference_bits():
    if Plastic.kernel is None:
        pytest.skip('numba not installed')
    rng = np.random.default_rng(1)
    k = 10 ** rng.uniform(5, 7, (5, 6))
    c = 10 ** rng.uniform(3, 5, (5, 6))
    params = 10 ** rng.uniform(0, 1, (5, 1))
    law = Plastic(np.full(6, 40.0))
    states = [law.init_state(k, c, params) for _ in range(2)]
    outs = [np.zeros((5, 6)), np.zeros((5, 6))]
    for _ in range(3):  # loading, then unloading below the largest compression
        delta = rng.uniform(-0.01, 0.05, (5, 6))
        ddelta = rng.uniform(-5, 5, (5, 6))
        args = (0.0, H_S, np.zeros((5, 7)), np.zeros((5, 7)), delta, ddelta, k, c, params)
        law.force(*args, states[0], outs[0], np.zeros((5, 7)))
        law.kernel(*args, states[1], outs[1], np.zeros((5, 7)))
        assert np.array_equal(outs[0], outs[1]) and np.array_equal(states[0], states[1])


def test_first_protocol_laws_run_through_the_adapter(numpy_path):
    chain, red, k, c, r, sc = _case()
    new = simulate_stepping(chain, k, c, sc, [Plastic(red)], [r])
    old = simulate_stepping(chain, k, c, sc, [LegacyPlastic(red)], [r])
    assert np.array_equal(new.a, old.a) and new.stable.all()
    assert np.abs(new.a - simulate(chain, k, c, sc).a).max() > 1.0  # the law did something


def test_compiled_loop_matches_the_numpy_loop():
    if not jit.available():
        pytest.skip('numba not installed')
    chain, red, k, c, r, sc = _case()
    blocks = [(0, 3), (3, 6)]
    args = (chain, k, c, sc, [Plastic(red), Plastic(red)], [r[:3], 2 * r[3:]], blocks)
    fast = simulate_stepping(*args)
    before = jit.use_compiled(False)
    try:
        ref = simulate_stepping(*args)
    finally:
        jit.use_compiled(before)
    peak = np.abs(ref.a).max()
    assert np.abs(fast.a - ref.a).max() <= 1e-9 * peak
    assert np.array_equal(fast.contact, ref.contact)
    assert np.abs(fast.element_force - ref.element_force).max() <= 1e-9 * np.abs(
        ref.element_force).max()


def test_one_set_alone_equals_it_inside_a_batch_with_laws():
    chain, red, k, c, r, sc = _case()
    batch = simulate_stepping(chain, k, c, sc, [Plastic(red)], [r])
    alone = simulate_stepping(chain, k[2], c[2], sc, [Plastic(red)], [r[2:3]])
    assert np.array_equal(alone.a[0], batch.a[2])


def test_threaded_chunks_give_the_bits_of_one_serial_run(monkeypatch):
    if not jit.compiled():
        pytest.skip('numba not in use')
    chain, red, k, c, r, sc = _case(rows=29)  # 4 groups of 8 rows, the last padded
    # law blocks that straddle the chunks' boundaries (rows 16 and 24 with 3 threads)
    blocks = [(0, 11), (11, 20), (20, 29)]
    args = (chain, k, c, sc, [Plastic(red)] * 3, [r[:11], 2 * r[11:20], r[20:]], blocks)
    monkeypatch.setenv('MKM_THREADS', '1')
    serial = simulate_stepping(*args)
    for threads in ('2', '3'):
        monkeypatch.setenv('MKM_THREADS', threads)
        chunked = simulate_stepping(*args)
        for name in ('x', 'v', 'a', 'contact', 'stable', 'element_force'):
            assert np.array_equal(getattr(chunked, name), getattr(serial, name)), name


def test_history_force_without_laws_on_both_paths():
    k, c = np.array(PAPER_K_OPT), np.array(PAPER_C_OPT)
    sc = Scenario(kind='force', duration_s=0.2, force_time_s=(0.0, 0.05, 1.0),
                  force_values_N=(0.0, 5e4, 5e4), substeps=2)
    fast = simulate(mkm7(), k, c, sc)
    before = jit.use_compiled(False)
    try:
        ref = simulate(mkm7(), k, c, sc)
    finally:
        jit.use_compiled(before)
    assert np.abs(fast.a - ref.a).max() <= 1e-9 * np.abs(ref.a).max()


@pytest.mark.parametrize('value', ['abc', '0', '-2', '1.5'])
def test_a_bad_thread_count_is_one_clear_input_error(value, monkeypatch):
    from mkm_ros.errors import InputError
    from mkm_ros.model import stepping_kernel
    monkeypatch.setenv('MKM_THREADS', value)
    with pytest.raises(InputError, match='MKM_THREADS'):
        stepping_kernel.threads()
    monkeypatch.setenv('MKM_THREADS', '2')
    assert stepping_kernel.threads() == 2
