"""Truth and Lighthouse estimate are of the same instant wherever the world is sampled."""

from __future__ import annotations

import numpy as np

from cosim.config import load_config
from cosim.world import World
from tests.conftest import CONFIGS


def test_samples_see_truth_and_estimate_of_the_same_instant() -> None:
    """At the recorder's rate and at rates that are no divisor of the steps, every sample after t = 0 pairs them.

    The dynamics step at t leaves the truth of t + 10 ms; the estimate of that instant is
    made at the end of t, so no sample falls between the two.
    """
    cfg = load_config(CONFIGS / "n5_quincunx_quadrotor.toml", ["duration_s=1.0"]).config
    world = World(cfg, 1)
    seen: list[tuple[float, float, float]] = []
    for rate in (cfg.record.sample_rate_hz, 30.0, 7.0):
        world.add_sampler(rate, lambda t, _sample: seen.append((t, world.estimator.time_s, world.dynamics.time_s)))
    world.run(cfg.duration_s)
    t, estimate, truth = np.array(seen).T
    later = t > 0.0
    assert later.sum() > 40
    np.testing.assert_allclose(estimate[later], truth[later], rtol=0, atol=1e-12)
    assert (truth[later] >= t[later] - 1e-12).all() and (truth[later] <= t[later] + 0.01 + 1e-12).all()
