"""Independent truth for the fitting tests: a two-mass Kelvin car into a rigid barrier.

Written from the physics with scipy's solve_ivp and this file's own constants; it imports
nothing from mkm_ros and shares no code with it (the fitting tests must be blind). The car is
a body (mass m_body) and a front structure (m_front) joined by one spring-damper (k, c). At
t = 0 the front structure hits the barrier and stops (plastic impact); it stays there while
the element pushes it forward, and leaves it as soon as the element would pull it. The body
acceleration is SAE X (negative while the car decelerates).
"""
import numpy as np
from scipy.integrate import solve_ivp

G_STANDARD = 9.80665


def two_mass_barrier(m_body, m_front, k, c, v0, t_end, dt):
    """(t (T,), body acceleration (T,) m/s², body travel (T,) m, barrier force (T,) N)."""
    t_eval = np.arange(0.0, t_end + dt / 2, dt)

    def held(_, s):  # s = [x_body, x_front, v_body, v_front]; front held at x_front
        f = k * (s[0] - s[1]) + c * (s[2] - s[3])
        return [s[2], 0.0, -f / m_body, 0.0]

    def free(_, s):
        f = k * (s[0] - s[1]) + c * (s[2] - s[3])
        return [s[2], s[3], -f / m_body, f / m_front]

    def pulls(_, s):
        return k * (s[0] - s[1]) + c * (s[2] - s[3])
    pulls.terminal, pulls.direction = True, -1

    first = solve_ivp(held, (0.0, t_end), [0.0, 0.0, v0, 0.0], events=pulls, dense_output=True,
                      rtol=1e-10, atol=1e-12, max_step=dt)
    t_sep = first.t_events[0][0] if first.t_events[0].size else np.inf
    state = np.empty((t_eval.size, 4))
    early = t_eval <= t_sep
    state[early] = first.sol(t_eval[early]).T
    if (~early).any():
        second = solve_ivp(free, (t_sep, t_end), first.sol(t_sep), dense_output=True,
                           rtol=1e-10, atol=1e-12, max_step=dt)
        state[~early] = second.sol(t_eval[~early]).T
    force = k * (state[:, 0] - state[:, 1]) + c * (state[:, 2] - state[:, 3])
    accel = -force / m_body
    barrier = np.where(early, -force, 0.0)  # on the car, SAE X: negative while pushing back
    return t_eval, accel, state[:, 0], barrier


def ar1_noise(rng, n, sigma, rho):
    """Stationary AR(1) noise of standard deviation sigma and lag-1 correlation rho."""
    e = rng.normal(0.0, sigma * np.sqrt(1.0 - rho ** 2), n)
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        out[i] = rho * out[i - 1] + e[i]
    return out
