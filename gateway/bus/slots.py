"""An attribute kept in a slot of its owner's shared state array.

The loop's state is one float64 array per corner (``gateway.runtime.fastpath``), read and written
by the compiled path and the Python path alike; the Python objects that own parts of it
(``Corner``, ``SensorCheck``, ``SequenceMonitor``) keep their values there, not in
attributes of their own, so there is one truth. Each declares its slots in one line::

    class SequenceMonitor:
        last = Slot(LAST, int, optional=True, readonly=True)

A :class:`Slot` reads and writes ``owner._m[index]``, ``_m`` being the owner's state as a
``memoryview`` of floats (``cast("memoryview[float]", state.data)``: one float a slot,
faster to index from Python than the array). The kinds, as the compiled path reads them:

=========================  =========================  =====================================
declared                   the attribute              the slot
=========================  =========================  =====================================
``Slot(i, float)``         a float                    the float
``Slot(i, int)``           ``int(slot)``              the integer, as a float
``Slot(i, bool)``          ``slot != 0``              1.0 or 0.0
``Slot(i, int,             None, or ``int(slot)``     −1.0 for None (any negative reads
optional=True)``                                      as None), else the integer
``Slot(i, float,           None, or the float         NaN for None
optional=True)``
``Slot(i, int or float,    the value as set (a plain  the value, as a float
mirrored=True)``           copy, ``_<name>_v``)
=========================  =========================  =====================================

*Mirrored*: a value the Python path reads on every frame and only the owner sets (a
constant of the compiled path): set, it goes to a plain instance attribute named
``_<name>_v`` (the name without leading underscores, e.g. ``_init_samples_v``; the hot
path reads it directly, the cheapest read in Python; a dataclass declares its type as a
``field(init=False, repr=False, compare=False)``) and to the slot for the compiled path.

A ``Slot`` is a ``property`` whose getter and setter are generated for its kind: the
reads and writes go through property's own ``__get__`` and ``__set__`` (C) into one small
Python function each, within a few ns of a hand-written property pair (a descriptor class
with ``__get__`` and ``__set__`` in Python costs about 20 ns, a third, more a read).
``__get__`` and ``__set__`` are declared for the type checker only, with the
attribute's type and the type it accepts (``Slot[int, int]``: ``obj.attr`` is an ``int``, a
``str`` assigned is an error; read-only, ``Slot[int, Never]``, anything assigned is).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Generic, Literal, Never, Protocol, Self, TypeVar, overload

T = TypeVar("T")
V = TypeVar("V")

_Getter = Callable[[Any], Any]
_Setter = Callable[[Any, Any], None]


class _Owner(Protocol):
    """What a slot's accessors see of its owner: the state as a ``memoryview`` of floats."""

    _m: memoryview[float]


def _float(i: int) -> tuple[_Getter, _Setter]:
    def get(obj: _Owner) -> float:
        return obj._m[i]

    def set_(obj: _Owner, value: float) -> None:
        obj._m[i] = value

    return get, set_


def _int(i: int) -> tuple[_Getter, _Setter]:
    def get(obj: _Owner) -> int:
        return int(obj._m[i])

    def set_(obj: _Owner, value: int) -> None:
        obj._m[i] = value

    return get, set_


def _bool(i: int) -> tuple[_Getter, _Setter]:
    def get(obj: _Owner) -> bool:
        return obj._m[i] != 0.0

    def set_(obj: _Owner, value: bool) -> None:
        obj._m[i] = 1.0 if value else 0.0

    return get, set_


def _optional_int(i: int) -> tuple[_Getter, _Setter]:
    def get(obj: _Owner) -> int | None:
        k = obj._m[i]
        return None if k < 0 else int(k)

    def set_(obj: _Owner, value: int | None) -> None:
        obj._m[i] = -1.0 if value is None else value

    return get, set_


def _optional_float(i: int) -> tuple[_Getter, _Setter]:
    def get(obj: _Owner) -> float | None:
        t = obj._m[i]
        return None if t != t else t

    def set_(obj: _Owner, value: float | None) -> None:
        obj._m[i] = math.nan if value is None else value

    return get, set_


def _mirrored(i: int, plain: str) -> tuple[_Getter, _Setter]:
    def set_(obj: Any, value: Any) -> None:
        setattr(obj, plain, value)  # the plain copy for the Python path
        obj._m[i] = value

    return operator.attrgetter(plain), set_


_KINDS: dict[tuple[type, bool], Callable[[int], tuple[_Getter, _Setter]]] = {
    (float, False): _float,
    (int, False): _int,
    (bool, False): _bool,
    (int, True): _optional_int,
    (float, True): _optional_float,
}


class Slot(property, Generic[T, V]):
    """An attribute of type ``T`` kept in slot ``index`` of the owner's state ``_m`` (the
    module's table of kinds): ``kind`` float, int or bool; ``optional``: None held as −1
    (int) or NaN (float); ``mirrored``: a plain copy too, ``_<name>_v``, the value as set;
    ``readonly``: no setter (the owner writes the slot through ``_m``); ``doc``: the
    attribute's docstring."""

    index: int
    kind: type
    optional: bool
    mirrored: bool
    name: str  #: the attribute's (once the owner's class is made)

    # the attribute's type T, the type it accepts V: T, Never when read-only
    @overload
    def __init__(
        self: Slot[T, T],
        index: int,
        kind: type[T],
        doc: str | None = None,
        *,
        optional: Literal[False] = False,
        mirrored: bool = False,
        readonly: Literal[False] = False,
    ) -> None: ...

    @overload
    def __init__(
        self: Slot[T, Never],
        index: int,
        kind: type[T],
        doc: str | None = None,
        *,
        optional: Literal[False] = False,
        readonly: Literal[True],
    ) -> None: ...

    @overload
    def __init__(
        self: Slot[T | None, T | None],
        index: int,
        kind: type[T],
        doc: str | None = None,
        *,
        optional: Literal[True],
        readonly: Literal[False] = False,
    ) -> None: ...

    @overload
    def __init__(
        self: Slot[T | None, Never],
        index: int,
        kind: type[T],
        doc: str | None = None,
        *,
        optional: Literal[True],
        readonly: Literal[True],
    ) -> None: ...

    def __init__(
        self,
        index: int,
        kind: type,
        doc: str | None = None,
        *,
        optional: bool = False,
        mirrored: bool = False,
        readonly: bool = False,
    ) -> None:
        if mirrored:
            if optional or readonly or kind not in (int, float):
                raise TypeError(f"Slot({index}): a mirrored slot is an int or a float, set")
            get, set_ = None, None  # built with the name (__set_name__)
        else:
            make = _KINDS.get((kind, optional))
            if make is None:
                what = f"optional {kind.__name__}" if optional else kind.__name__
                raise TypeError(
                    f"Slot({index}): no slot of kind {what} (float, int, bool; optional "
                    "int or float)"
                )
            get, set_ = make(index)
        self.index, self.kind, self.optional, self.mirrored = index, kind, optional, mirrored
        super().__init__(get, None if readonly else set_, None, doc)
        self.__doc__ = doc  # (a property subclass's own would shadow it)

    def __set_name__(self, owner: type, name: str) -> None:
        if self.mirrored:  # the accessors of the plain copy, now that its name is known
            plain = f"_{name.lstrip('_')}_v"
            doc = self.__doc__
            super().__init__(*_mirrored(self.index, plain), None, doc)
            self.__doc__ = doc  # not attrgetter's
        super().__set_name__(owner, name)  # type: ignore[misc]  # (3.10+, not in typeshed)
        self.name = name

    def __repr__(self) -> str:
        how = "".join(
            f", {k}=True"
            for k, v in (
                ("optional", self.optional),
                ("mirrored", self.mirrored),
                ("readonly", self.fset is None and not self.mirrored),
            )
            if v
        )
        return f"Slot({self.index}, {self.kind.__name__}{how}): {getattr(self, 'name', '?')}"

    if TYPE_CHECKING:  # at run time property's own (C), calling the generated accessors

        @overload
        def __get__(self, instance: None, owner: type, /) -> Self: ...

        @overload
        def __get__(self, instance: object, owner: type | None = None, /) -> T: ...

        def __get__(self, instance: object, owner: type | None = None, /) -> T | Self: ...

        def __set__(self, instance: object, value: V, /) -> None: ...
