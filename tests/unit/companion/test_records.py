"""fast_init: the same frozen dataclass, a cheaper constructor."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pytest

from companion.control.allocation import AllocationResult
from companion.link.decode import AisContact
from companion.guidance.avoidance import AvoidanceResult, ConeAvoidance
from companion.guidance.colregs import ColregsMemory, ContactMemory
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, PilotOutput, VelocityPlan
from companion.records import fast_init
from companion.tracking import Report

RECORDS = (AisContact, AllocationResult, AvoidanceResult, ConeAvoidance, ColregsMemory, ContactMemory, Obstacle, PilotMemory,
           PilotOutput, Report, VelocityPlan)


@fast_init
@dataclass(frozen=True, slots=True, eq=False)
class _Sample:
    a: int
    b: list = field(default_factory=list)
    c: str = "c"
    d: float = field(default=1.5, kw_only=True)
    seen: list = field(default_factory=list, kw_only=True)

    def __post_init__(self):
        self.seen.append(self.a)


def _state(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _as_generated(cls, *args, **kwargs):
    obj = object.__new__(cls)
    cls.__dataclass_init__(obj, *args, **kwargs)
    return obj


def test_that_arguments_defaults_factories_keywords_and_post_init_are_those_of_the_generated_init():
    for args, kwargs in (((1,), {}), ((1, [2], "x"), {"d": 3.0}), ((), {"a": 4, "c": "y", "seen": [9]})):
        fast, gen = _Sample(*args, **kwargs), _as_generated(_Sample, *args, **kwargs)
        assert _state(fast) == _state(gen)
    x, y = _Sample(1), _Sample(1)
    assert x.b is not y.b and x.b == []                  # a fresh default per instance
    assert _Sample(5).seen == [5]                        # __post_init__ ran
    with pytest.raises(TypeError):
        _Sample(1, [], "c", 2.0)                          # d is keyword-only
    with pytest.raises(TypeError):
        _Sample()                                         # a is required
    with pytest.raises(dataclasses.FrozenInstanceError):
        x.a = 2
    assert dataclasses.replace(x, c="z").c == "z" and dataclasses.replace(x, c="z").a == 1


def test_that_every_record_of_the_step_keeps_its_signature_and_stays_frozen():
    import inspect

    def params(fn):
        return [(p.name, p.kind, p.default is inspect.Parameter.empty) for p in inspect.signature(fn).parameters.values()]
    for cls in RECORDS:
        assert params(cls.__init__) == params(cls.__dataclass_init__), cls
        assert "__slots__" in cls.__dict__ and cls.__dataclass_params__.frozen
    ob = Obstacle("a", np.zeros(2), np.ones(2), 3.5, 2.0)
    assert _state(ob) == {"ident": "a", "pos_ned_m": ob.pos_ned_m, "vel_ned_mps": ob.vel_ned_mps,
                          "disc_radius_m": 3.5, "hull_radius_m": 2.0, "pos_sigma_m": 0.0,
                          "disc_growth_mps": 0.0}
    with pytest.raises(dataclasses.FrozenInstanceError):
        ob.disc_radius_m = 1.0
    mem = ColregsMemory({"a": ContactMemory("give_way", 1.0, 5.0)})
    assert mem == _as_generated(ColregsMemory, {"a": ContactMemory("give_way", 1.0, 5.0)})
    with pytest.raises(TypeError):
        mem.contacts["b"] = None                          # its __post_init__ made the mapping read-only
    assert PilotMemory().mode == "free" and PilotMemory().sides == {}


@pytest.mark.parametrize("builder", ["fast_init", "fast_new"])
def test_that_classes_it_cannot_handle_are_refused(builder):
    from companion import records

    @dataclass(frozen=True)
    class NoSlots:
        a: int

    @dataclass(slots=True)
    class NotFrozen:
        a: int

    @dataclass(frozen=True, slots=True)
    class HiddenField:
        a: int
        b: int = field(default=0, init=False)
    for cls in (NoSlots, NotFrozen, HiddenField):
        with pytest.raises(TypeError):
            getattr(records, builder)(cls)


def test_that_fast_new_builds_what_the_class_builds_frozen_and_of_the_class():
    from companion.records import fast_new
    new = fast_new(_Sample)
    for args, kwargs in (((1,), {}), ((1, [2], "x"), {"d": 3.0}), ((), {"a": 4, "c": "y", "seen": [9]})):
        built, made = new(*args, **kwargs), _Sample(*args, **kwargs)
        assert type(built) is _Sample and _state(built) == _state(made)
    x, y = new(1), new(1)
    assert x.b is not y.b and x.b == [] and new(5).seen == [5]   # a fresh default each; __post_init__ ran
    with pytest.raises(TypeError):
        new(1, [], "c", 2.0)                                       # d is keyword-only
    with pytest.raises(TypeError):
        new()                                                      # a is required
    with pytest.raises(dataclasses.FrozenInstanceError):
        x.a = 2
    assert dataclasses.replace(x, c="z").c == "z" and isinstance(dataclasses.replace(x, c="z"), _Sample)


def test_that_fast_new_builds_every_record_it_is_used_for_as_its_class_does():
    from companion.records import fast_new
    from sim_bridge.world import ShipState
    x = np.arange(3.0)
    cases = {
        PilotOutput: (0.1, "colregs", "ts1", 2.5, x, x, x, x, 0.8, x, x, None, None, {"a": "give_way"},
                      {"a": "15/16"}, ("a",), ("m",), 4.0),
        PilotMemory: ("free", x, ColregsMemory(), {"a": "port"}, frozenset("a"), None, frozenset(), None),
        VelocityPlan: ("free", None, 1.0, x, x, {}, ColregsMemory(), [], 1.0, 2.0, None, (False,), [0.1]),
        AllocationResult: (x, x, x, x, "optimal", 3, 1.0, x, 2),
        AvoidanceResult: (x, "optimal", False, 1, 1.0),
        Obstacle: ("a", x[:2], x[1:], 3.5, 2.0),
        ShipState: ("a", x, x, True, 3.5, 2.0),
    }
    for cls, args in cases.items():
        built = fast_new(cls)(*args)
        assert type(built) is cls and _state(built) == _state(cls(*args)), cls
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(built, dataclasses.fields(cls)[0].name, None)
    with pytest.raises(TypeError):
        fast_new(ColregsMemory)(1, 2)                               # the class's own signature
