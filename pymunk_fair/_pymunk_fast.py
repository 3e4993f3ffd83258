"""Every use of pymunk's internals, behind a small interface with pymunk's public API as the
fallback.

The world reads and writes its bodies as float records through ``pymunk.batch`` (per-body
Python access costs far more than the physics). Each substep of each world makes three pymunk
calls: write the records (velocities and forces, or forces only), step the space, read the
records (positions and velocities). This module makes them:

* **fast path**, on the pymunk versions in :data:`FAST_VERSIONS` (the ones whose
  ``pymunk/batch.py`` it was checked against): the C iterators that ``set_space_bodies`` /
  ``get_space_bodies`` call, run directly with their C argument struct built once, and the C
  step of the space without ``Space.step``'s Python checks (this package queues no additions,
  removals or callbacks during a step, and the scenario validates every mass);
* **public path**, on any other pymunk with ``pymunk.batch`` (6.7 and later), or when the
  environment variable ``PYMUNK_FAIR_PUBLIC_PHYSICS=1`` is set (read at import; tests may
  also set :data:`FAST` to False before building worlds): ``pymunk.batch.set_space_bodies`` /
  ``get_space_bodies`` and ``Space.step``.

Both paths run the same C code on the same numbers, so the results are the same bit for bit
(``tests/test_pymunk_fast.py``); the fast one saves a few microseconds of Python per call.

Record layouts (floats per body, the packing order of every pymunk since 6.7): :data:`GET`
px, py, vx, vy; :data:`SET` vx, vy, fx, fy; :data:`SET_FORCE` fx, fy. Records follow the
space's body iteration order (:func:`body_ids`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import pymunk
import pymunk.batch as pb

__all__ = [
    "FAST",
    "FAST_VERSIONS",
    "GET",
    "SET",
    "SET_FORCE",
    "SpaceRecords",
    "body_ids",
    "clear_bias",
    "float_stride",
    "space_stepper",
    "substep_spaces",
]

#: pymunk versions whose batch.py the fast path mirrors (its struct and iterator names).
FAST_VERSIONS = ("7.4.0",)
#: Setting this environment variable to 1 forces the public path.
PUBLIC_ENV = "PYMUNK_FAIR_PUBLIC_PHYSICS"

GET = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY
SET = pb.BodyFields.VELOCITY | pb.BodyFields.FORCE
SET_FORCE = pb.BodyFields.FORCE
# Floats per field, in packing order (pymunk.batch.get_body_layout exists from 7.4 only).
_FIELD_FLOATS = (
    (pb.BodyFields.POSITION, 2),
    (pb.BodyFields.VELOCITY, 2),
    (pb.BodyFields.FORCE, 2),
)


def _load_internals() -> tuple[Any, Any, Any, Any] | None:
    """pymunk's cffi ``ffi`` and ``lib`` and the two batch iterators, or None where the fast
    path does not apply (unknown version, forced off, or a build without them)."""
    if os.environ.get(PUBLIC_ENV, "0") == "1" or pymunk.version not in FAST_VERSIONS:
        return None
    try:
        from pymunk._chipmunk_cffi import ffi, lib

        get_fn = ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched")
        set_fn = ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched")
        if not hasattr(pb.Buffer, "_float_arr"):
            return None
    except (ImportError, AttributeError):  # pragma: no cover - other pymunk builds
        return None
    return ffi, lib, get_fn, set_fn


_INTERNALS = _load_internals()
#: Whether new :class:`SpaceRecords` take the fast path (False: the public one).
FAST = _INTERNALS is not None
# The fast substep's C functions, looked up once.
_C_CALLS = (None if _INTERNALS is None else
            (_INTERNALS[1].cpSpaceEachBody, _INTERNALS[1].cpSpaceStep, *_INTERNALS[2:]))


def float_stride(fields: pb.BodyFields) -> int:
    """Floats per body record of ``fields`` (a combination of position, velocity, force)."""
    return sum(size for field, size in _FIELD_FLOATS if field in fields)


def body_ids(space: pymunk.Space) -> np.ndarray:
    """``Body.id`` of every body of ``space`` in record order, (n_bodies,) uintp."""
    buf = pb.Buffer()
    pb.get_space_bodies(space, pb.BodyFields.BODY_ID, buf)
    return np.frombuffer(buf.int_buf(), dtype=np.uintp)


def clear_bias(body: pymunk.Body) -> None:
    """Zero ``body``'s bias velocities, as in a new body.

    Chipmunk's solver leaves the position-correction (bias) velocity of a step's contacts in
    the body, to be used by the next step's position update; pymunk has no setter for it. A
    position update of zero seconds uses it and zeroes it without moving anything
    (p + (v + v_bias) * 0 = p).
    """
    pymunk.Body.update_position(body, 0.0)


def space_stepper(space: pymunk.Space) -> Callable[[float], None]:
    """A function stepping ``space`` by its argument in seconds: the C step on the fast path
    (without ``Space.step``'s Python part), else ``space.step``."""
    if FAST:
        return partial(_INTERNALS[1].cpSpaceStep, space._space)
    return space.step


class _Records:
    """One layout's records of one space in a numpy array, read or written through
    ``pymunk.batch``.

    ``get`` appends into the buffer and would grow it (realloc) when a record reaches the end
    of the storage, so the storage holds one spare record and is never grown (numpy memory is
    never reallocated by C).
    """

    def __init__(self, fields: pb.BodyFields, n_records: int,
                 storage: np.ndarray | None, fast: bool) -> None:
        stride = float_stride(fields)
        self.fields = fields
        # ``storage``: a contiguous float64 view of (n_records + 1) * stride floats owned by
        # the caller (one row of a shared array), else our own.
        self.storage = (np.zeros((n_records + 1) * stride, dtype=np.float64)
                        if storage is None else storage)
        self.records = self.storage[: n_records * stride].reshape(n_records, stride)
        self.buf = pb.Buffer()
        self.buf.set_float_buf(self.storage)
        self.n_floats = n_records * stride
        self.data = None
        if fast:
            ffi = _INTERNALS[0]
            data = ffi.new("pmBatchedData *")  # what get/set_space_bodies build per call
            data.fields = fields.value
            data.floatArray = self.buf._float_arr
            data.intArray = self.buf._int_arr
            self.data = data


class SpaceRecords:
    """The three record sets of one ``pymunk.Space`` and its step.

    ``set_records`` (R, 4) vx, vy, fx, fy and ``force_records`` (R, 2) fx, fy are written
    into the bodies, ``get_records`` (R, 4) px, py, vx, vy are read from them (R records in
    body iteration order). ``storage``: three flat float64 arrays of (R + 1) * stride floats
    to hold them (rows of a batch's shared arrays), else they are allocated here.
    """

    def __init__(
        self, space: pymunk.Space, n_records: int,
        storage: tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None] = (
            None, None, None),
    ) -> None:
        self.fast = FAST
        self.n_records = n_records
        self._set, self._force, self._get = (
            _Records(fields, n_records, st, self.fast)
            for fields, st in zip((SET, SET_FORCE, GET), storage, strict=True)
        )
        self.set_records = self._set.records
        self.force_records = self._force.records
        self.get_records = self._get.records
        self.bind(space)

    def bind(self, space: pymunk.Space) -> None:
        """Serve ``space`` from now on (a new episode's space); the records are zeroed."""
        self.space = space
        for rec in (self._set, self._force, self._get):
            rec.records[:] = 0.0
        if self.fast:
            self.handles = (
                space._space,
                self._set.buf._float_arr, self._set.data, self._set.n_floats,
                self._force.buf._float_arr, self._force.data, self._force.n_floats,
                self._get.buf._float_arr, self._get.data,
            )


def substep_spaces(spaces: list[SpaceRecords], full: list[bool], h: float) -> None:
    """One substep of every space: space k writes its ``set_records`` (``full[k]``) or only
    its ``force_records`` into its bodies, steps by ``h`` seconds and reads its
    ``get_records`` back. The spaces must all have been made on the same path."""
    if spaces[0].fast:
        each_body, c_step, get_fn, set_fn = _C_CALLS
        for space, whole in zip(spaces, full, strict=True):
            (c_space, set_arr, set_data, set_n, force_arr, force_data, force_n,
             get_arr, get_data) = space.handles
            # What set_space_bodies, Space.step and get_space_bodies do, inlined.
            if whole:
                set_arr.num = 0  # the iterator reads from the start of the array
                each_body(c_space, set_fn, set_data)
                set_arr.num = set_n
            else:
                force_arr.num = 0
                each_body(c_space, set_fn, force_data)
                force_arr.num = force_n
            c_step(c_space, h)
            get_arr.num = 0
            each_body(c_space, get_fn, get_data)
        return
    for space, whole in zip(spaces, full, strict=True):
        records = space._set if whole else space._force
        pb.set_space_bodies(space.space, records.fields, records.buf)
        space.space.step(h)
        space._get.buf.clear()
        pb.get_space_bodies(space.space, GET, space._get.buf)
