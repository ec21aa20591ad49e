"""Time-zero offset: first contact a little after (or before) the data's t = 0."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.simulate import SimResult


def _cubic_weights(w: np.ndarray) -> tuple:
    """Return Keys' cubic convolution weights (a = -1/2) of samples i-1 .. i+2 at i + w.

    A shift between the model's samples interpolated linearly loses up to 5 % of a 100 Hz
    component at half a 1 ms step; with the jump at contact (the response was free flight
    right up to a grid time) the error had a local minimum at every whole step: the fitted
    offsets of the blind trigger cases stopped at whole milliseconds (6.0000, 9.0003, -7.0000
    ms). The cubic reproduces the samples at whole steps and a smooth pulse between them
    (Keys 1981, IEEE Trans. ASSP 29: third-order accurate).
    """
    w2, w3 = w * w, w * w * w
    return (0.5 * (-w3 + 2.0 * w2 - w), 1.5 * w3 - 2.5 * w2 + 1.0,
            0.5 * (-3.0 * w3 + 4.0 * w2 + w), 0.5 * (w3 - w2))


class TimeOffset(Effect):
    """A trigger or time-zero error (SAE J211 time zero: first contact).

    The whole response is delayed by tau. Its residual signature is the time derivative of the
    pulse.
    """

    name = 'time_offset'
    meaning = "time-zero offset: first contact happens a little after (or before) the data's t = 0"
    reference = 'SAE J211-1 (time zero); domain notes: residual shaped like the pulse derivative'
    # bounds: +-20 ms, the whole rise of a frontal pulse; an offset beyond it would be the pulse
    params = (EffectParam('offset_s', 's', -0.020, 0.020, False, 0.0,
                          "time of first contact on the data's clock (> 0: after t = 0)"),)
    signal = 'pulse_derivative'
    kind = 'transform'

    def probes(self, scales):
        # offsets up to the time the measured pulse needs to reach 10 % of its peak, either way;
        # a late contact first (the starts from other chains take the first probe): a trigger
        # that fires before contact is the usual error, contact before t = 0 would show as a
        # pulse already under way in the pre-trigger record
        onset = float(np.clip(scales.get('onset_s') or 0.005, 0.001, 0.020))
        return self.clip(np.array([[0.5 * onset], [onset], [-0.5 * onset]]))

    def start_chain(self, chain, uniform):
        """Return the uniform chain: a trigger error is fitted with a chain that has no delay.

        The reference was fitted with contact at t = 0: a late contact is taken up there by a
        soft front (elements on their lower stiffness bound), and from that chain a shifted
        clock only moves the delay from the front to the offset where it costs less. The
        uniform chain of the data's stiffness carries none of it: from it at every probe (an
        LM track of its own) the offset is searched where the chain cannot stand in for it.
        Measured on the blind 8-mass trigger delay with a load-cell wall (seeds 30 / 29):
        the offset 11.0 and 10.0 ms for 11.6 and 9.3 ms (4.3 and 7.0 ms without this start).
        """
        return uniform

    def transform(self, sim: SimResult, params: np.ndarray) -> SimResult:
        """Return the response delayed by tau = params[:, 0] (s).

        Free flight at v0 until a step before contact, the model's motion after it, the step
        between interpolated (``_cubic_weights``); positions keep the data's origin (the body
        at t = 0).
        """
        tau = np.asarray(params, float).reshape(-1)
        dt = sim.t_s[1] - sim.t_s[0]
        # output steps before t = 0 where a contact came before it (SimResult.lead_a)
        steps = int(np.ceil(-tau.min() / dt)) if np.any(tau < 0.0) else 0
        t = np.concatenate([dt * np.arange(-steps, 0), sim.t_s])
        n = sim.t_s.size
        v0 = sim.scenario.v0_mps
        q = (t[None, :] - tau[:, None]) / dt  # fractional model sample of each data time
        touching = q >= 0.0
        # free flight until a step before contact; from there the interpolation runs from the
        # state a step before contact to the model's first samples, so that a contact between
        # two grid times moves the response continuously (a force that steps up at contact, a
        # damper's, would otherwise jump whenever a grid time crosses it)
        before = q < -1.0
        q = np.clip(q, -1.0, n - 1.0)
        i0 = np.minimum(np.floor(q).astype(int), n - 2)
        weights = _cubic_weights((q - i0)[..., None])
        rows = np.arange(tau.size)[:, None]
        # the model's samples i0-1 .. i0+2 in an array with the free-flight states two and one
        # steps before contact first (indices 0, 1) and the last sample repeated past the end
        taps = [np.minimum(i0 + j + 1, n + 1) for j in range(4)]

        def shift(arr, pre, early, late):  # the steps before t = 0 too
            head = [np.broadcast_to(s, arr[:, :1].shape) for s in (early, late)]
            ext = np.concatenate(head + [arr], axis=1)
            out = sum(wt * ext[rows, tap] for wt, tap in zip(weights, taps))
            return np.where(before[..., None], pre, out)

        t_rel = (t[None, :] - tau[:, None])[..., None]
        if sim.scenario.kind == 'barrier':  # the data integrate v0 from their own t = 0
            x = shift(sim.x, v0 * t_rel, -2.0 * v0 * dt, -v0 * dt) + v0 * tau[:, None, None]
            v = shift(sim.v, v0, v0, v0)
        else:  # the force scenario starts at rest
            x, v = shift(sim.x, 0.0, 0.0, 0.0), shift(sim.v, 0.0, 0.0, 0.0)
        a = shift(sim.a, 0.0, 0.0, 0.0)
        contact = np.where(touching, sim.contact[rows, np.maximum(i0, 0)], False)
        force = (None if sim.element_force is None else
                 shift(sim.element_force, 0.0, 0.0, 0.0)[:, steps:])
        return replace(sim, x=x[:, steps:], v=v[:, steps:], a=a[:, steps:],
                       contact=contact[:, steps:], element_force=force,
                       lead_a=a[:, :steps] if steps else None)
