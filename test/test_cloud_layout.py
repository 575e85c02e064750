"""``read_points``: any row layout reads the same points as a point-by-point reference, and
the cost follows the data, never the ``height`` a header claims."""

from __future__ import annotations

import struct
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_common.cloud_layout import (
    FLOAT32,
    FLOAT64,
    UINT32,
    CloudLayoutError,
    Field,
    read_points,
    unpack_detections,
)

REQUIRED = {'id': (UINT32,), 'u': (FLOAT32, FLOAT64), 'v': (FLOAT32, FLOAT64)}
#: A functional deadline for one read of an empty cloud (it takes microseconds).
DEADLINE_S = 60.0


@st.composite
def layouts(draw):
    """``(fields, point_step, width, height, row_step, big_endian, data, points)``: a random
    layout of id/u/v points, padded between fields, points and rows."""
    kind = draw(st.sampled_from([FLOAT32, FLOAT64]))
    size = 4 if kind == FLOAT32 else 8
    order = draw(st.permutations(['id', 'u', 'v']))
    offsets, offset = {}, 0
    for name in order:
        offset += draw(st.integers(0, 3))
        offsets[name] = offset
        offset += 4 if name == 'id' else size
    point_step = offset + draw(st.integers(0, 5))
    width, height = draw(st.integers(0, 6)), draw(st.integers(0, 5))
    row_step = point_step * width + draw(st.integers(0, 7))
    big = draw(st.booleans())
    prefix = '>' if big else '<'
    values = draw(st.lists(st.tuples(st.integers(0, 2**32 - 1), st.floats(width=32),
                                     st.floats(width=32)),
                           min_size=width * height, max_size=width * height))
    data = bytearray(draw(st.binary(min_size=row_step * height, max_size=row_step * height)))
    for index, (i, u, v) in enumerate(values):
        start = (index // width) * row_step + (index % width) * point_step
        struct.pack_into(prefix + 'I', data, start + offsets['id'], i)
        fmt = prefix + ('f' if kind == FLOAT32 else 'd')
        struct.pack_into(fmt, data, start + offsets['u'], u)
        struct.pack_into(fmt, data, start + offsets['v'], v)
    fields = [Field('id', offsets['id'], UINT32), Field('u', offsets['u'], kind),
              Field('v', offsets['v'], kind)]
    return fields, point_step, width, height, row_step, big, bytes(data), values


@settings(max_examples=200, deadline=None)
@given(layouts())
def test_any_row_layout_reads_the_points_in_order(layout):
    fields, point_step, width, height, row_step, big, data, values = layout
    points = read_points(fields, point_step, width, height, row_step, big, data,
                         what='cloud', required=REQUIRED)
    assert points.size == len(values)
    np.testing.assert_array_equal(points['id'], [i for i, _, _ in values])
    np.testing.assert_array_equal(points['u'], np.array([u for _, u, _ in values], np.float32))
    np.testing.assert_array_equal(points['v'], np.array([v for _, _, v in values], np.float32))
    assert all(points.dtype[n].isnative for n in points.dtype.names)


def _read_in_time(**sizes):
    """``read_points`` of an id/u/v cloud with ``sizes`` in a worker; its outcome, or
    ``'unfinished'`` after :data:`DEADLINE_S`."""
    fields = [Field('id', 0, UINT32), Field('u', 4, FLOAT32), Field('v', 8, FLOAT32)]
    outcome: list[object] = ['unfinished']

    def read():
        try:
            outcome[0] = read_points(fields, 12, sizes['width'], sizes['height'],
                                     sizes['row_step'], False, sizes['data'], what='cloud',
                                     required=REQUIRED)
        except CloudLayoutError as exc:
            outcome[0] = exc

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(DEADLINE_S)
    return outcome[0]


@pytest.mark.parametrize('height', [2**32 - 1, 2**62])
def test_an_empty_cloud_of_many_rows_is_read_without_walking_them(height):
    points = _read_in_time(width=0, height=height, row_step=0, data=b'')
    assert isinstance(points, np.ndarray) and points.size == 0


def test_sizes_that_do_not_match_the_data_are_refused_before_any_row_is_read():
    refused = _read_in_time(width=0, height=2**32 - 1, row_step=4, data=bytes(60))
    assert isinstance(refused, CloudLayoutError) and 'holds 60 bytes' in str(refused)
    refused = _read_in_time(width=5, height=1, row_step=12, data=bytes(12))
    assert isinstance(refused, CloudLayoutError)
    refused = _read_in_time(width=1, height=5, row_step=-12, data=bytes(0))
    assert isinstance(refused, CloudLayoutError)


def test_a_many_row_cloud_of_detections_unpacks_every_row():
    fields = [Field('id', 0, UINT32), Field('u', 4, FLOAT32), Field('v', 8, FLOAT32)]
    rows = np.zeros(3, dtype=[('id', '<u4'), ('u', '<f4'), ('v', '<f4'), ('pad', 'V4')])
    rows['id'], rows['u'], rows['v'] = [7, 8, 9], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]
    ids, uv, size = unpack_detections(fields, 12, 1, 3, 16, False, rows.tobytes())
    assert ids.tolist() == [7, 8, 9] and size is None
    np.testing.assert_array_equal(uv, [[1.0, 4.0], [2.0, 5.0], [3.0, 6.0]])
