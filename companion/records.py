"""Frozen result records with a cheaper constructor.

The pilot builds some sixty fields of frozen dataclasses a step (its output, its memory, the plan, the
allocation and avoidance results, one record per contact). A frozen dataclass's generated ``__init__``
sets each field through ``object.__setattr__`` (its own ``__setattr__`` refuses), about 0.3 us a field
here. :func:`fast_init` replaces that ``__init__`` of a ``@dataclass(frozen=True, slots=True)`` class
with one that stores each argument through the field's slot descriptor (``member_descriptor.__set__``,
a C call that skips the attribute lookup): half the cost. The class stays the same dataclass: the same
fields, defaults, default factories, keyword-only fields and ``__post_init__``; still frozen (assigning
a field raises ``FrozenInstanceError``); ``dataclasses.replace``, ``fields`` and ``asdict`` work as before.

:func:`fast_new` gives the few records built every pilot step a builder function a third of even that
(~0.7 against ~2.2 us for the 18 fields of the pilot's output): it fills a plain twin of the class (the
same slots, no frozen ``__setattr__``: one specialized attribute store a field) and makes it an instance of
the class by ``__class__`` assignment, which CPython allows between classes of one slot layout. What it
returns is an instance like any other (frozen, the same fields, defaults, factories and ``__post_init__``).
"""

from __future__ import annotations

import dataclasses
import inspect

_FACTORY = object()   # the default of a field with a default_factory: built in the call, once per instance


def _fields(cls: type, what: str) -> tuple:
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__}: {what} is for @dataclass(frozen=True, slots=True) classes")
    if not params.init:
        raise TypeError(f"{cls.__name__}: {what} needs the dataclass's own __init__ (init=True)")
    fields = dataclasses.fields(cls)
    init = getattr(cls, "__dataclass_init__", cls.__init__)
    if [*inspect.signature(init).parameters][1:] != [f.name for f in fields]:
        raise TypeError(f"{cls.__name__}: {what} handles neither InitVar nor init=False fields")
    return fields


def _arguments(f, env: dict, keyword: list, positional: list, body: list) -> None:
    """One field's parameter (default, or the factory marker) and its factory call into the generated text."""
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


def fast_init(cls: type) -> type:
    """Give the frozen, slotted dataclass ``cls`` a descriptor-setting ``__init__`` (same signature); returns it."""
    fields = _fields(cls, "fast_init")
    env: dict = {"_FACTORY": _FACTORY}
    positional, keyword, body = [], [], []
    for f in fields:
        slot = inspect.getattr_static(cls, f.name)
        if type(slot).__name__ != "member_descriptor":
            raise TypeError(f"{cls.__name__}.{f.name}: not a slot")
        env[f"_set_{f.name}"] = slot.__set__
        _arguments(f, env, keyword, positional, body)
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


def fast_new(cls: type):
    """A function that builds a ``cls`` (a frozen, slotted dataclass) from its ``__init__``'s arguments (the
    same signature and semantics), by a twin's attribute stores and ``__class__`` assignment (see above)."""
    fields = _fields(cls, "fast_new")
    slots = cls.__dict__["__slots__"]
    if cls.__bases__ != (object,) or tuple(slots) != tuple(f.name for f in fields):
        raise TypeError(f"{cls.__name__}: fast_new needs the fields as the slots, in order, and no base class")
    twin = type(f"_{cls.__name__}Twin", (), {"__slots__": tuple(slots)})
    probe = object.__new__(twin)
    probe.__class__ = cls   # TypeError here, at import, if CPython does not take the two layouts as one
    env: dict = {"_FACTORY": _FACTORY, "_new": object.__new__, "_twin": twin, "_cls": cls}
    positional, keyword, body = [], [], ["    self = _new(_twin)"]
    for f in fields:
        _arguments(f, env, keyword, positional, body)
        body.append(f"    self.{f.name} = {f.name}")
    body.append("    self.__class__ = _cls")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    body.append("    return self")
    args = ", ".join([*positional, *(["*", *keyword] if keyword else [])])
    exec(f"def new({args}):\n" + "\n".join(body) + "\n", env)   # noqa: S102 (our own text)
    new = env["new"]
    new.__qualname__ = new.__name__ = f"new_{cls.__name__}"
    new.__doc__ = f"A {cls.__name__}, as {cls.__name__}(...) builds it (records.fast_new)."
    return new
