"""Anti-UAV annotation readers: both layouts, folders, and clear errors on malformed files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uav_predict.data.annotations import (
    IR_IMAGE_SIZE_PX,
    MAX_COORDINATE_PX,
    RGB_IMAGE_SIZE_PX,
    read_annotations,
    read_sequence,
)
from uav_predict.errors import AnnotationError


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding='utf-8')
    return path


def test_txt_centres_absent_frames_and_separators(tmp_path: Path) -> None:
    path = write(tmp_path / 'seq_a.txt', '10,20,4,6\n0,0,0,0\n1 2\t3 5\n 7, 8, 2, 2 \n\n\n')
    seq = read_sequence(path)
    assert seq.name == 'seq_a'
    assert seq.image_size_px == IR_IMAGE_SIZE_PX
    assert seq.source == path
    assert seq.frames == 4  # trailing blank lines are not frames
    np.testing.assert_array_equal(seq.centers_px[[0, 2, 3]], [[12, 23], [2.5, 4.5], [8, 9]])
    assert np.all(np.isnan(seq.centers_px[1]))
    np.testing.assert_array_equal(seq.present, [True, False, True, True])


def test_txt_float_boxes_and_zero_size_box_is_present(tmp_path: Path) -> None:
    seq = read_sequence(write(tmp_path / 's.txt', '10.5,20.25,1.0,0.5\n13,12,0,0\n'))
    np.testing.assert_allclose(seq.centers_px, [[11.0, 20.5], [13.0, 12.0]])


@pytest.mark.parametrize(('text', 'line', 'words'), [
    ('1,2,3,4\n1,2,3\n', 2, 'expected 4 values'),
    ('1,2,3,4\n1,2,3,4,5\n', 2, 'expected 4 values'),
    ('1,2,a,4\n', 1, 'not a number'),
    ('1,2,3,4\n1,nan,3,4\n', 2, 'non-finite'),
    ('1,2,-3,4\n', 1, 'negative'),
    ('1,2,3,4\n\n1,2,3,4\n', 2, 'blank line'),
])
def test_malformed_txt_names_file_and_line(tmp_path: Path, text: str, line: int,
                                           words: str) -> None:
    path = write(tmp_path / 'bad.txt', text)
    with pytest.raises(AnnotationError, match=words) as info:
        read_sequence(path)
    assert str(path) in str(info.value)
    assert f'line {line}' in str(info.value)


def test_json_trusts_exist_and_handles_empty_boxes(tmp_path: Path) -> None:
    data = {'exist': [1, 0, 0, 1, 1],
            'gt_rect': [[10, 20, 4, 6], [5, 5, 2, 2], [], [0, 0, 0, 0], [1, 1, 2, 2]]}
    ir = read_sequence(write(tmp_path / 'seq1' / 'IR_label.json', json.dumps(data)))
    rgb = read_sequence(write(tmp_path / 'seq1' / 'RGB_label.json', json.dumps(data)))
    assert ir.name == 'seq1/IR_label'
    assert ir.image_size_px == IR_IMAGE_SIZE_PX
    assert rgb.image_size_px == RGB_IMAGE_SIZE_PX
    # frame 1 has a box but exist=0; frame 3 says exist=1 but has no box
    np.testing.assert_array_equal(ir.present, [True, False, False, False, True])
    np.testing.assert_array_equal(ir.centers_px[[0, 4]], [[12, 23], [2, 2]])


@pytest.mark.parametrize(('text', 'words'), [
    ('{"exist": [1], "gt_rect": [[1, 2, 3]]}', 'frame 0'),
    ('{"exist": [1, 2], "gt_rect": [[1, 2, 3, 4], [1, 2, 3, 4]]}', 'frame 1'),
    ('{"exist": [1], "gt_rect": [[1, 2, 3, 4], [1, 2, 3, 4]]}', 'has 1 frames'),
    ('{"exist": [1], "gt_rect": [["a", 2, 3, 4]]}', 'non-number'),
    ('{"gt_rect": []}', '"exist"'),
    ('{"exist": [1],\n "gt_rect": [[1, 2, 3, 4]', 'line 2'),
])
def test_malformed_json_names_file_and_place(tmp_path: Path, text: str, words: str) -> None:
    path = write(tmp_path / 'IR_label.json', text)
    with pytest.raises(AnnotationError, match=words) as info:
        read_sequence(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(('text', 'line'), [
    ('1,2,3,4\n1e30,199,24,9\n', 2),  # gave an FDE of 6.1e28 px
    ('1.5e308,199,1.5e308,9\n', 1),  # the centre overflowed to inf: silently "absent"
    ('1,2,3,4\n1,2,3,4\n1,-100001,3,4\n', 3),
    ('1,2,3,100000.5\n', 1),
])
def test_txt_values_beyond_the_bound_are_errors(tmp_path: Path, text: str, line: int) -> None:
    path = write(tmp_path / 'huge.txt', text)
    with pytest.raises(AnnotationError, match=f'line {line}: .*beyond 100000 px') as info:
        read_sequence(path)
    assert str(path) in str(info.value)


def test_txt_values_at_the_bound_are_kept(tmp_path: Path) -> None:
    bound = MAX_COORDINATE_PX
    seq = read_sequence(write(tmp_path / 'edge.txt', f'{-bound},{bound},{bound},0\n'))
    np.testing.assert_array_equal(seq.centers_px, [[-bound / 2, bound]])


@pytest.mark.parametrize(('rect', 'frame'), [
    ([1e30, 199, 24, 9], 1),
    ([1, 2, 10 ** 400, 4], 1),  # float() of this integer overflows
    ([1.5e308, 1, 1.5e308, 1], 1),
])
def test_json_values_beyond_the_bound_are_errors(tmp_path: Path, rect: list, frame: int) -> None:
    data = {'exist': [1, 0], 'gt_rect': [[1, 2, 3, 4], rect]}  # exist=0 does not hide it
    path = write(tmp_path / 'IR_label.json', json.dumps(data))
    with pytest.raises(AnnotationError, match=f'frame {frame}: .*beyond 100000 px') as info:
        read_sequence(path)
    assert str(path) in str(info.value)
    assert len(str(info.value)) < len(str(path)) + 200


@pytest.mark.parametrize('text', ['1e400', '[' * 100_000, '9' * 5000])
def test_json_that_python_cannot_parse_is_an_annotation_error(tmp_path: Path,
                                                              text: str) -> None:
    path = write(tmp_path / 'IR_label.json', text)
    with pytest.raises(AnnotationError):
        read_sequence(path)


def test_errors_quote_at_most_80_characters_of_a_line(tmp_path: Path) -> None:
    long_line = '1,' * 1_000_000 + '1'
    path = write(tmp_path / 'long.txt', f'1,2,3,4\n{long_line}\n')
    with pytest.raises(AnnotationError, match='line 2: expected 4 values') as info:
        read_sequence(path)
    assert len(str(info.value)) < len(str(path)) + 160
    assert str(info.value).endswith('...')
    path = write(tmp_path / 'word.txt', '1,2,3,' + 'x' * 10_000 + '\n')
    with pytest.raises(AnnotationError, match='not a number') as info:
        read_sequence(path)
    assert len(str(info.value)) < len(str(path)) + 160
    rect = ['a'] * 100_000
    path = write(tmp_path / 'IR_label.json', json.dumps({'exist': [1], 'gt_rect': [rect]}))
    with pytest.raises(AnnotationError, match='frame 0') as info:
        read_sequence(path)
    assert len(str(info.value)) < len(str(path)) + 160


def test_folder_recursive_sorted_att_ignored(tmp_path: Path) -> None:
    write(tmp_path / 'b.txt', '1,1,2,2\n')
    write(tmp_path / 'a.txt', '1,1,2,2\n')
    write(tmp_path / 'att' / 'a.txt', '1,0,0,1,0,1,1,1,0,0\n')  # 10 flags: would not parse
    write(tmp_path / 'README.md', 'not an annotation')
    write(tmp_path / 'x' / 'IR_label.json', '{"exist": [1], "gt_rect": [[0, 0, 2, 2]]}')
    names = [s.name for s in read_annotations(tmp_path)]
    assert names == ['a', 'b', 'x/IR_label']


def test_missing_or_empty_inputs_are_errors(tmp_path: Path) -> None:
    with pytest.raises(AnnotationError, match='neither a file nor a folder'):
        read_annotations(tmp_path / 'nope')
    with pytest.raises(AnnotationError, match='no annotation files'):
        read_annotations(tmp_path)
    with pytest.raises(AnnotationError, match='not an annotation file'):
        read_sequence(write(tmp_path / 'x.csv', '1,2,3,4\n'))
    (tmp_path / 'bin.txt').write_bytes(b'\xff\xfe\x00\x01')
    with pytest.raises(AnnotationError, match='UTF-8'):
        read_sequence(tmp_path / 'bin.txt')


@pytest.mark.data
def test_real_annotations(shared_data: Path) -> None:
    val = read_annotations(shared_data / 'anti_uav410' / 'val')
    assert len(val) == 90
    assert all(s.image_size_px == IR_IMAGE_SIZE_PX for s in val)
    assert sum(s.frames for s in val) == 94711
    assert sum(int((~s.present).sum()) for s in val) == 2157  # the 0,0,0,0 lines
    sample = shared_data / 'anti_uav_rgbt_sample' / '20190925_213001_1_2'
    ir, rgb = read_annotations(sample)  # sorted: IR_label before RGB_label
    assert (ir.name, rgb.name) == ('20190925_213001_1_2/IR_label',
                                   '20190925_213001_1_2/RGB_label')
    assert (ir.frames, rgb.frames) == (936, 936)
    # IR: 885 boxes with exist=1 (4 more exist=1 frames carry no box); RGB: 895 with exist=1
    assert (int(ir.present.sum()), int(rgb.present.sum())) == (885, 895)
    assert rgb.image_size_px == RGB_IMAGE_SIZE_PX
