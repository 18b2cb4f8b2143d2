"""Frozen result records with a cheaper constructor.

The pilot builds some sixty fields of frozen dataclasses a step (its output, its memory, the plan, the
allocation and avoidance results, one record per contact). A frozen dataclass's generated ``__init__``
sets each field through ``object.__setattr__`` (its own ``__setattr__`` refuses), about 0.3 us a field
here. :func:`fast_init` replaces that ``__init__`` of a ``@dataclass(frozen=True, slots=True)`` class
with one that stores each argument through the field's slot descriptor (``member_descriptor.__set__``,
a C call that skips the attribute lookup): half the cost. The class stays the same dataclass: the same
fields, defaults, default factories, keyword-only fields and ``__post_init__``; still frozen (assigning
a field raises ``FrozenInstanceError``); ``dataclasses.replace``, ``fields`` and ``asdict`` work as before.
"""

from __future__ import annotations

import dataclasses
import inspect

_FACTORY = object()   # the default of a field with a default_factory: built in the call, once per instance


def fast_init(cls: type) -> type:
    """Give the frozen, slotted dataclass ``cls`` a descriptor-setting ``__init__`` (same signature); returns it."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__}: fast_init is for @dataclass(frozen=True, slots=True) classes")
    if not params.init:
        raise TypeError(f"{cls.__name__}: fast_init needs the dataclass's own __init__ (init=True)")
    fields = dataclasses.fields(cls)
    if [*inspect.signature(cls.__init__).parameters][1:] != [f.name for f in fields]:
        raise TypeError(f"{cls.__name__}: fast_init handles neither InitVar nor init=False fields")
    env: dict = {"_FACTORY": _FACTORY}
    positional, keyword, body = [], [], []
    for f in fields:
        slot = inspect.getattr_static(cls, f.name)
        if type(slot).__name__ != "member_descriptor":
            raise TypeError(f"{cls.__name__}.{f.name}: not a slot")
        env[f"_set_{f.name}"] = slot.__set__
        if f.default is not dataclasses.MISSING:
            env[f"_default_{f.name}"] = f.default
            arg = f"{f.name}=_default_{f.name}"
        elif f.default_factory is not dataclasses.MISSING:
            env[f"_factory_{f.name}"] = f.default_factory
            arg = f"{f.name}=_FACTORY"
            body.append(f"    if {f.name} is _FACTORY:\n        {f.name} = _factory_{f.name}()")
        else:
            arg = f.name
        (keyword if f.kw_only else positional).append(arg)
        body.append(f"    _set_{f.name}(self, {f.name})")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    args = ", ".join(["self", *positional, *(["*", *keyword] if keyword else [])])
    exec(f"def __init__({args}):\n" + ("\n".join(body) or "    pass") + "\n", env)   # noqa: S102 (our own text)
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__dataclass_init__ = cls.__init__    # the generated one, kept (tests compare the two)
    cls.__init__ = init
    return cls
