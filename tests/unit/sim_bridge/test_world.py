"""The in-process world: all vessels in one compiled RK4 call, against one vessel at a time."""

import numpy as np

from companion.scenario import load_scenario
from companion.vessel import rk4_step
from sim_bridge.world import initial_world, models_for, step_world, step_world_previous


def test_that_the_batched_step_equals_the_per_vessel_step_and_traffic_keeps_its_velocity():
    sc = load_scenario("config/scenarios/paper_case2.toml")
    models = models_for(sc)
    rng = np.random.default_rng(0)
    a = b = initial_world(sc)
    for _ in range(50):
        tau = {s.name: rng.uniform(-2, 2, 3) for s in a.ships if s.controlled}
        wind = {s.name: rng.uniform(-0.2, 0.2, 3) for s in a.ships if s.controlled}
        a, b = step_world(models, a, tau, 0.05, wind), step_world_previous(models, b, tau, 0.05, wind)
    for sa, sb in zip(a.ships, b.ships):
        np.testing.assert_allclose(sa.eta, sb.eta, atol=1e-12)
        np.testing.assert_allclose(sa.nu, sb.nu, atol=1e-12)
    assert a.t_s == b.t_s


def test_that_one_step_is_the_single_vessel_rk4_and_the_input_is_not_mutated():
    sc = load_scenario("config/scenarios/paper_case2.toml")
    models = models_for(sc)
    w0 = initial_world(sc)
    etas = [s.eta.copy() for s in w0.ships]
    name = next(s.name for s in w0.ships if s.controlled)
    tau = np.array([1.0, -0.5, 0.2])
    w1 = step_world(models, w0, {name: tau}, 0.1)
    s0 = w0.ship(name)
    eta, nu = rk4_step(models[name], s0.eta, s0.nu, tau, 0.1)
    np.testing.assert_array_equal(w1.ship(name).eta, eta)
    np.testing.assert_array_equal(w1.ship(name).nu, nu)
    for s, e in zip(w0.ships, etas):
        np.testing.assert_array_equal(s.eta, e)


def test_that_substeps_give_the_same_world_as_that_many_calls_in_a_row():
    sc = load_scenario("config/scenarios/paper_case2.toml")
    models = models_for(sc)
    rng = np.random.default_rng(1)
    a = b = c = initial_world(sc)
    for _ in range(20):
        tau = {s.name: rng.uniform(-2, 2, 3) for s in a.ships if s.controlled}
        wind = {s.name: rng.uniform(-0.2, 0.2, 3) for s in a.ships if s.controlled}
        a = step_world(models, a, tau, 0.05, wind, substeps=3)
        c = step_world_previous(models, c, tau, 0.05, wind, substeps=3)
        for _ in range(3):
            b = step_world(models, b, tau, 0.05, wind)
        for sa, sb in zip(a.ships, b.ships):   # bit for bit, controlled and traffic
            np.testing.assert_array_equal(sa.eta, sb.eta)
            np.testing.assert_array_equal(sa.nu, sb.nu)
        assert a.t_s == b.t_s == c.t_s
    for sa, sc_ in zip(a.ships, c.ships):
        np.testing.assert_allclose(sa.eta, sc_.eta, atol=1e-12)


def test_that_the_world_records_keep_their_signature_and_stay_frozen():
    """ShipState and WorldState take records.fast_init's constructor: the same fields and signature, still frozen."""
    import dataclasses
    import inspect

    import pytest

    from sim_bridge.world import ShipState, WorldState

    def params(fn):
        return [(p.name, p.kind, p.default is inspect.Parameter.empty) for p in inspect.signature(fn).parameters.values()]
    for cls in (ShipState, WorldState):
        assert params(cls.__init__) == params(cls.__dataclass_init__), cls
    s = ShipState("a", np.array([1.0, 2.0, 0.5]), np.array([0.3, 0.0, 0.0]), True, 3.5, 2.0)
    w = WorldState(1.5, (s,))
    assert (s.name, s.controlled, s.disc_radius_m, s.hull_radius_m, w.t_s, w.ships) == ("a", True, 3.5, 2.0, 1.5, (s,))
    assert s.eta.tolist() == [1.0, 2.0, 0.5] and w.ship("a") is s
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.eta = np.zeros(3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.t_s = 2.0
