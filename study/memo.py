"""A function's last result, kept for a call with the very objects of its last call.

The setup of a run and the pole test's loop parts are cached per frozen plant,
numerics and scenario (``functools.lru_cache``), whose key hashes each
dataclass field by field at every call: about 1 us an object, a few us of a
simulation's Python. A GA, a campaign or a loop of ``simulate()`` passes the
same objects call after call; as they are frozen, their identity says their
value, and :func:`last_result` answers such a call without hashing them.
"""

from __future__ import annotations

import functools
import operator


def last_result(fn):
    """``fn``, returning its last result again when called with the same objects (``is``) as its last call.

    For functions of frozen objects only (an equal but other object goes to ``fn``). Thread-safe: the last call
    is kept as one tuple, replaced whole.

    Examples
    --------
    >>> @last_result
    ... def area(shape):
    ...     return shape[0] * shape[1]
    >>> box = (2.0, 3.0)
    >>> area(box), area(box)  # the second call returns the first result
    (6.0, 6.0)
    """
    last = [((), None)]  # (args, result) of the last call

    @functools.wraps(fn)
    def wrapper(*args):
        last_args, result = last[0]
        if len(args) == len(last_args) and all(map(operator.is_, args, last_args)):
            return result
        result = fn(*args)
        last[0] = (args, result)
        return result

    return wrapper
