"""Property-based tests of the annotation readers (hypothesis): any input, any failure mode.

Whatever a ``.txt`` or ``.json`` annotation file holds (random text, random bytes, random JSON,
or nearly-valid boxes with extreme, non-finite or misplaced values), :func:`read_sequence`
either raises :class:`AnnotationError` or returns a valid sequence: ``[F, 2]`` centres, NaN in
both columns where absent, finite and within ``MAX_COORDINATE_PX`` everywhere else. No other
exception escapes. Each reader sees ``3 x EXAMPLES`` generated files per run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uav_predict.data.annotations import MAX_COORDINATE_PX, AnnotatedSequence, read_sequence
from uav_predict.errors import AnnotationError

EXAMPLES = 300
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope='module')
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder for the whole module (hypothesis reruns a test body, not its fixtures)."""
    return tmp_path_factory.mktemp('fuzz') / 'seq'


def check(path: Path) -> AnnotatedSequence | None:
    """Read ``path``; an AnnotationError is fine, any other exception fails the test."""
    try:
        seq = read_sequence(path)
    except AnnotationError as exc:
        message = str(exc)
        assert '\n' not in message, 'errors are one line'
        assert len(message) < len(str(path)) + 300, 'error quotes too much input'
        return None
    centres = seq.centers_px
    assert centres.ndim == 2 and centres.shape[1] == 2
    assert centres.dtype == np.float64
    absent = np.isnan(centres)
    np.testing.assert_array_equal(absent[:, 0], absent[:, 1])  # both or neither
    present = centres[~absent[:, 0]]
    assert np.isfinite(present).all()
    assert (np.abs(present) <= MAX_COORDINATE_PX).all()
    return seq


def write_text(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_bytes(text.encode('utf-8', errors='surrogatepass'))
    return path


def write_bytes(folder: Path, name: str, data: bytes) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_bytes(data)
    return path


# Numbers as annotation tools (and corruption) write them: ordinary pixels, the absent box's
# zeros, huge and tiny magnitudes, NaN/inf, integers beyond float range.
NUMBERS = st.one_of(
    st.integers(min_value=-2000, max_value=2000),
    st.just(0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-2e5, max_value=2e5),
    st.integers(min_value=-(10 ** 400), max_value=10 ** 400),
)
TOKENS = st.one_of(
    NUMBERS.map(str),
    NUMBERS.map(repr),
    st.sampled_from(['', '-', '1e', 'nan', '-inf', 'Infinity', '1_000', '0x10', '1,5', '١٢',
                     '\ufeff1', 'None', '+0', '-0.0']),
    st.text(max_size=6),
)
SEPARATORS = st.sampled_from([',', ' ', '\t', ', ', ',,', ' , ', ';'])


@st.composite
def txt_files(draw: st.DrawFn) -> str:
    """Mostly 4-field lines, some with 3 or 5 fields, odd tokens, blank lines, line endings."""
    lines = []
    for _ in range(draw(st.integers(0, 12))):
        if draw(st.integers(0, 9)) == 0:
            lines.append(draw(st.sampled_from(['', ' ', '\t', '\ufeff'])))
            continue
        count = draw(st.sampled_from([4, 4, 4, 4, 3, 5]))
        fields = [draw(TOKENS if draw(st.integers(0, 3)) == 0 else NUMBERS.map(str))
                  for _ in range(count)]
        lines.append(draw(SEPARATORS).join(fields))
    ending = draw(st.sampled_from(['\n', '\r\n', '\r']))
    return ending.join(lines) + draw(st.sampled_from(['', ending, ending * 3]))


@given(text=st.text(max_size=400))
@FUZZ
def test_txt_arbitrary_text(folder: Path, text: str) -> None:
    check(write_text(folder, 'a.txt', text))


@given(data=st.binary(max_size=400))
@FUZZ
def test_txt_arbitrary_bytes(folder: Path, data: bytes) -> None:
    check(write_bytes(folder, 'b.txt', data))


@given(text=txt_files())
@FUZZ
def test_txt_nearly_valid_boxes(folder: Path, text: str) -> None:
    seq = check(write_text(folder, 'c.txt', text))
    if seq is not None:  # one frame per non-trailing line
        assert seq.frames == len(text.rstrip().splitlines()) if text.strip() else seq.frames == 0


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | NUMBERS | st.text(max_size=8),
    lambda children: st.lists(children, max_size=6)
    | st.dictionaries(st.sampled_from(['exist', 'gt_rect', 'x', '']), children, max_size=4),
    max_leaves=30,
)
RECTS = st.one_of(
    st.lists(NUMBERS, min_size=4, max_size=4),
    st.just([]),
    st.just([0, 0, 0, 0]),
    st.lists(NUMBERS, max_size=6),
    JSON_VALUES,
)
FLAGS = st.one_of(st.sampled_from([0, 1, 1, 1]), JSON_VALUES)


@st.composite
def json_files(draw: st.DrawFn) -> str:
    """``{"exist": [...], "gt_rect": [...]}`` with mostly plausible, sometimes broken entries."""
    frames = draw(st.integers(0, 8))
    exist = [draw(FLAGS) for _ in range(frames)]
    rects = [draw(RECTS) for _ in range(frames + draw(st.sampled_from([0, 0, 0, 1, -1])))]
    data: dict = {'exist': exist, 'gt_rect': rects}
    if draw(st.integers(0, 9)) == 0:
        data.pop(draw(st.sampled_from(['exist', 'gt_rect'])))
    return json.dumps(data, allow_nan=True)


@given(text=st.text(max_size=400))
@FUZZ
def test_json_arbitrary_text(folder: Path, text: str) -> None:
    check(write_text(folder, 'IR_label.json', text))


@given(value=JSON_VALUES)
@FUZZ
def test_json_arbitrary_structures(folder: Path, value: object) -> None:
    check(write_text(folder, 'RGB_label.json', json.dumps(value, allow_nan=True)))


@given(text=json_files())
@FUZZ
def test_json_nearly_valid_boxes(folder: Path, text: str) -> None:
    seq = check(write_text(folder, 'IR_label.json', text))
    if seq is not None:
        data = json.loads(text)
        assert seq.frames == len(data['gt_rect'])
        for flag, centre in zip(data['exist'], seq.centers_px, strict=True):
            if not flag:
                assert math.isnan(centre[0])
