"""Tests for td3x.sim.filters: the Butterworth action filter against scipy's float64 reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from td3x.sim import filters

DT = 0.05  # 20 Hz control rate
CUTOFF_HZ = 2.0
N_CHANNELS = 6


def _run(filt: filters.ButterworthFilter, xs: np.ndarray) -> np.ndarray:
    """Applies the filter sample by sample over xs (T, n_channels) under jit; returns (T, n)."""

    def body(state, x):
        y, state = filters.apply(filt, state, x)
        return state, y

    state0 = filters.init_state(filt, xs.shape[1])
    _, ys = jax.jit(lambda s, x: jax.lax.scan(body, s, x))(state0, jnp.asarray(xs, jnp.float32))
    return np.asarray(ys)


def _amplitude_at(ys: np.ndarray, freq_hz: float, fs: float) -> np.ndarray:
    """Least-squares amplitude of a sinusoid of freq_hz in each column of ys."""
    n = np.arange(ys.shape[0])
    basis = np.stack(
        [np.cos(2 * np.pi * freq_hz / fs * n), np.sin(2 * np.pi * freq_hz / fs * n)], 1
    )
    coef, *_ = np.linalg.lstsq(basis, ys, rcond=None)
    return np.hypot(coef[0], coef[1])


@pytest.mark.parametrize("order", [1, 2, 4])
def test_stepwise_apply_matches_sosfilt(order):
    filt = filters.make_butterworth(order, CUTOFF_HZ, DT)
    assert filt.sos.shape == ((order + 1) // 2, 6)
    assert filt.sos.dtype == jnp.float32
    xs = np.random.default_rng(order).normal(size=(300, N_CHANNELS))
    ref = scipy.signal.sosfilt(
        scipy.signal.butter(order, CUTOFF_HZ, fs=1 / DT, output="sos"), xs, axis=0
    )
    np.testing.assert_allclose(_run(filt, xs), ref, atol=2e-5, rtol=0)


@pytest.mark.parametrize("order", [1, 2, 4])
def test_dc_gain_is_one(order):
    filt = filters.make_butterworth(order, CUTOFF_HZ, DT)
    ys = _run(filt, np.full((200, N_CHANNELS), 0.3))
    np.testing.assert_allclose(ys[-1], 0.3, rtol=1e-5)


@pytest.mark.parametrize("order", [1, 2, 4])
def test_near_nyquist_attenuation_matches_sosfreqz(order):
    fs = 1 / DT
    filt = filters.make_butterworth(order, CUTOFF_HZ, DT)
    sos64 = scipy.signal.butter(order, CUTOFF_HZ, fs=fs, output="sos")
    n = np.arange(400)
    transient = 100
    # Alternating +-1 is the Nyquist frequency, where the bilinear-transform Butterworth has zeros.
    alternating = np.tile(((-1.0) ** n)[:, None], (1, N_CHANNELS))
    _, h_nyq = scipy.signal.sosfreqz(sos64, worN=[fs / 2], fs=fs)
    ys = _run(filt, alternating)[transient:]
    assert np.max(np.abs(ys)) < 1e-5
    np.testing.assert_allclose(np.max(np.abs(ys)), np.abs(h_nyq[0]), atol=1e-5)
    # Just below Nyquist (0.4 fs = 8 Hz) the gain is small but non-zero: compare the amplitude.
    f_hi = 0.4 * fs
    sine = np.tile(np.cos(2 * np.pi * 0.4 * n)[:, None], (1, N_CHANNELS))
    _, h_hi = scipy.signal.sosfreqz(sos64, worN=[f_hi], fs=fs)
    amp = _amplitude_at(_run(filt, sine)[transient:], f_hi, fs)
    assert np.abs(h_hi[0]) < 0.2  # clearly attenuated at 4x the cutoff
    np.testing.assert_allclose(amp, np.abs(h_hi[0]), rtol=1e-3, atol=1e-6)


def test_jit_vmap_over_batches_equals_eager_loop():
    filt = filters.make_butterworth(4, CUTOFF_HZ, DT)
    batch, steps = 8, 30
    xs = np.random.default_rng(7).normal(size=(steps, batch, N_CHANNELS)).astype(np.float32)

    def body(state, x):
        y, state = jax.vmap(filters.apply, in_axes=(None, 0, 0))(filt, state, x)
        return state, y

    state0 = jax.vmap(lambda _: filters.init_state(filt, N_CHANNELS))(jnp.arange(batch))
    _, ys_vmap = jax.jit(lambda s, x: jax.lax.scan(body, s, x))(state0, jnp.asarray(xs))

    ys_loop = np.zeros_like(xs)
    for b in range(batch):
        state = filters.init_state(filt, N_CHANNELS)
        for t in range(steps):
            y, state = filters.apply(filt, state, jnp.asarray(xs[t, b]))
            ys_loop[t, b] = np.asarray(y)
    np.testing.assert_allclose(np.asarray(ys_vmap), ys_loop, atol=1e-6, rtol=0)


def test_stacked_filters_of_equal_order_vmap_over_cutoffs():
    cutoffs = [1.0, 5.0]
    stacked = jax.tree.map(
        lambda *leaves: jnp.stack(leaves),
        *[filters.make_butterworth(2, c, DT) for c in cutoffs],
    )
    xs = np.random.default_rng(3).normal(size=(100, N_CHANNELS)).astype(np.float32)

    def run_one(filt):
        def body(state, x):
            y, state = filters.apply(filt, state, x)
            return state, y

        return jax.lax.scan(body, filters.init_state(filt, N_CHANNELS), jnp.asarray(xs))[1]

    ys = np.asarray(jax.jit(jax.vmap(run_one))(stacked))
    for i, c in enumerate(cutoffs):
        ref = scipy.signal.sosfilt(scipy.signal.butter(2, c, fs=1 / DT, output="sos"), xs, axis=0)
        np.testing.assert_allclose(ys[i], ref, atol=2e-5, rtol=0)


@pytest.mark.parametrize("n_sections", [0, 2])
def test_identity_filter_passes_input_through(n_sections):
    filt = filters.identity_filter(n_sections)
    assert filters.init_state(filt, N_CHANNELS).z.shape == (n_sections, 2, N_CHANNELS)
    xs = np.random.default_rng(11).normal(size=(50, N_CHANNELS)).astype(np.float32)
    np.testing.assert_array_equal(_run(filt, xs), xs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"order": 0}, "order"),
        ({"order": -2}, "order"),
        ({"order": 2.5}, "order"),
        ({"order": True}, "order"),
        ({"cutoff_hz": 0.0}, "cutoff_hz"),
        ({"cutoff_hz": -1.0}, "cutoff_hz"),
        ({"cutoff_hz": 10.0}, "cutoff_hz"),  # exactly Nyquist at 20 Hz
        ({"cutoff_hz": 25.0}, "cutoff_hz"),
        ({"cutoff_hz": float("nan")}, "cutoff_hz"),
        ({"control_dt": 0.0}, "control_dt"),
        ({"control_dt": -0.05}, "control_dt"),
        ({"control_dt": float("inf")}, "control_dt"),
    ],
)
def test_invalid_design_raises_naming_the_field(kwargs, field):
    args = {"order": 2, "cutoff_hz": CUTOFF_HZ, "control_dt": DT} | kwargs
    with pytest.raises(ValueError, match=field):
        filters.make_butterworth(**args)


def test_invalid_state_and_sample_shapes_raise():
    filt = filters.make_butterworth(2, CUTOFF_HZ, DT)
    with pytest.raises(ValueError, match="n_channels"):
        filters.init_state(filt, 0)
    with pytest.raises(ValueError, match="n_sections"):
        filters.identity_filter(-1)
    with pytest.raises(ValueError, match="x must have shape"):
        filters.apply(filt, filters.init_state(filt, N_CHANNELS), jnp.zeros(5))


def test_saturated_state_feeds_the_applied_output_back_by_hand():
    # One section [b0, b1, b2, 1, a1, a2] = [0.5, 0.25, 0.125, 1, -0.5, 0.25], one channel.
    filt = filters.ButterworthFilter(sos=jnp.array([[0.5, 0.25, 0.125, 1.0, -0.5, 0.25]]))
    state = filters.FilterState(z=jnp.array([[[0.2], [0.1]]]))
    x = jnp.array([1.0])
    y, plain = filters.apply(filt, state, x)
    np.testing.assert_allclose(y, [0.5 * 1.0 + 0.2])  # y = b0 x + z0 = 0.7
    np.testing.assert_allclose(plain.z[0, :, 0], [0.25 + 0.5 * 0.7 + 0.1, 0.125 - 0.25 * 0.7])
    # Only 0.3 could be applied: the recursion sees 0.3, the input terms stay.
    held = filters.saturated(filt, state, x, jnp.array([0.3]))
    np.testing.assert_allclose(held.z[0, :, 0], [0.25 + 0.5 * 0.3 + 0.1, 0.125 - 0.25 * 0.3])
    # Applying the filter's own output changes nothing; no sections, no state.
    same = filters.saturated(filt, state, x, y)
    np.testing.assert_allclose(same.z, plain.z)
    off = filters.identity_filter()
    empty = filters.init_state(off, 1)
    assert filters.saturated(off, empty, x, jnp.array([0.0])).z.shape == (0, 2, 1)


def test_anti_windup_releases_a_held_command_without_the_backswing():
    """A filtered step clipped to a limit for a while, then dropped to zero: the wound-up filter
    swings back past zero (it integrated the unclipped input); the anti-windup one settles from
    the applied value, with less back-swing and less total variation."""
    filt = filters.make_butterworth(2, 3.0, 0.05)
    limit = 0.2

    def run(anti_windup: bool) -> np.ndarray:
        state, applied = filters.init_state(filt, 1), []
        for k in range(40):
            x = jnp.array([1.0 if k < 20 else 0.0])
            y, new = filters.apply(filt, state, x)
            out = jnp.clip(y, -limit, limit)
            state = filters.saturated(filt, state, x, out) if anti_windup else new
            applied.append(float(out[0]))
        return np.array(applied)

    wound, fixed = run(False), run(True)
    np.testing.assert_allclose(wound[:20], fixed[:20])  # both held at the limit
    assert wound[20:].min() < -0.05 and fixed[20:].min() > -0.02
    variation = [np.abs(np.diff(a[19:])).sum() for a in (wound, fixed)]
    assert variation[1] < 0.8 * variation[0]
