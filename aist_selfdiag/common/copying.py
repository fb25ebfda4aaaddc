"""The estimators' copies for the fault guard (onboard.faults.EstimatorGuard): what
copy.deepcopy gives, made cheaper. Numbers, short lists of numbers and float arrays are the
most of an estimator's state, and deepcopy's dispatch per item costs more than copying them
(docs/performance.md, "The fault guard's copies")."""

from __future__ import annotations

import copy
from collections.abc import Iterable

import numpy as np

_ATOMIC = frozenset({int, float, bool, str, type(None)})


def _plain(items: list | tuple) -> bool:
    return all(type(x) in _ATOMIC for x in items)


def copy_value(v: object, memo: dict) -> object:
    """copy.deepcopy(v, memo), with the common cases taken directly: numbers and strings
    as they are, a tuple of them as it is, a list of them as a new list, a float array as a
    copy of the same layout. Lists and arrays go through the memo, so two references to one
    object still share its copy."""
    t = type(v)
    if t in _ATOMIC:
        return v
    if t is tuple and _plain(v):
        return v
    if (t is list and _plain(v)) or (t is np.ndarray and v.dtype.kind == 'f'):
        c = memo.get(id(v))
        if c is None:
            c = memo[id(v)] = list(v) if t is list else v.copy(order='K')
            memo.setdefault(id(memo), []).append(v)  # kept alive, as deepcopy does
        return c
    return copy.deepcopy(v, memo)


def copy_attributes(src: object, dst: object, memo: dict, shared: Iterable[str] = (),
                    skip: Iterable[str] = ()) -> None:
    """Sets dst's attributes to copy_value of src's, except: the containers named in shared
    become new ones of the same items (items never changed once added), and those named in
    skip are left out (views the caller makes again)."""
    shared, skip = frozenset(shared), frozenset(skip)
    d = dst.__dict__
    for k, v in src.__dict__.items():
        if k in skip:
            continue
        d[k] = copy.copy(v) if k in shared else copy_value(v, memo)


def copy_object(obj: object, memo: dict, shared: Iterable[str] = ()) -> object:
    """A __deepcopy__ for a plain object: a new one of its type with copy_attributes."""
    new = object.__new__(type(obj))
    memo[id(obj)] = new
    copy_attributes(obj, new, memo, shared)
    return new
