"""Tests of the ``uav-synth`` subcommands generate, plot and export-bag (run in-process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from synth_presets import PAPER, paper_yaml

from uav_synth.cli import main
from uav_synth.dataset import ARRAYS_NAME, MANIFEST_NAME, load_dataset


def _generate(out: Path, *extra: str, count: int = 8, seed: int = 1) -> int:
    return main(['generate', '--count', str(count), '--seed', str(seed), '--out', str(out),
                 '--no-progress', *extra])


def test_generate_writes_a_loadable_dataset_with_statistics(tmp_path, capsys):
    out = tmp_path / 'ds'
    assert _generate(out, '--workers', '1', '--config', str(PAPER)) == 0
    printed = capsys.readouterr().out
    assert 'wrote 8 trajectories' in printed and 'rejected left_image' in printed
    ds = load_dataset(out)
    assert len(ds) == 8
    meta = ds.metadata
    assert meta['seed'] == 1 and meta['accepted'] == 8
    assert meta['candidates'] == 8 + sum(meta['rejections'].values())
    assert ds.config['camera']['near_m'] == 10.0 and ds.config['flight'] == 'plan'


def test_output_is_byte_identical_whatever_the_worker_count(tmp_path):
    # the paper preset: about three candidates per accepted one, so 80 accepted take the chunks
    # of 16, 32, 64 and 128 candidates, spread over the workers, the last one cut short
    a, b = tmp_path / 'a', tmp_path / 'b'
    assert _generate(a, '--workers', '1', '--config', str(PAPER), count=80) == 0
    assert _generate(b, '--workers', '2', '--config', str(PAPER), count=80) == 0
    assert load_dataset(a).metadata['candidates'] > 16 + 32 + 64
    for name in (MANIFEST_NAME, ARRAYS_NAME):
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_existing_output_needs_overwrite(tmp_path, capsys):
    out = tmp_path / 'ds'
    assert _generate(out, count=3) == 0
    before = (out / ARRAYS_NAME).read_bytes()
    assert _generate(out, count=4, seed=2) == 2
    assert 'already exists' in capsys.readouterr().err
    assert (out / ARRAYS_NAME).read_bytes() == before
    assert _generate(out, '--overwrite', count=4, seed=2) == 0
    assert len(load_dataset(out)) == 4


def test_config_file_is_used_and_unknown_keys_are_named(tmp_path, capsys):
    good = tmp_path / 'good.yaml'
    good.write_text('camera:\n  sensor: anti_uav_ir\ntrajectory:\n  fps: [30, 40]\n')
    out = tmp_path / 'ds'
    assert _generate(out, '--config', str(good), count=3) == 0
    ds = load_dataset(out)
    assert all(r.intrinsics.width_px == 640 and 30 <= r.fps <= 40 for r in ds)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('trajectory:\n  frame_rate: [10, 20]\n')
    assert _generate(tmp_path / 'other', '--config', str(bad)) == 2
    err = capsys.readouterr().err
    assert 'trajectory.frame_rate' in err and 'bad.yaml' in err
    assert not (tmp_path / 'other').exists()


def test_default_config_file_equals_built_in_defaults(tmp_path, project_root):
    a, b = tmp_path / 'a', tmp_path / 'b'
    assert _generate(a, count=3) == 0
    assert _generate(b, '--config', str(project_root / 'config' / 'defaults' / 'synth.yaml'),
                     count=3) == 0
    assert (a / ARRAYS_NAME).read_bytes() == (b / ARRAYS_NAME).read_bytes()


def test_invalid_values_give_config_errors(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('camera:\n  near_m: 30\n  far_m: 10\n')
    assert _generate(tmp_path / 'x', '--config', str(bad)) == 2
    assert 'far_m=10' in capsys.readouterr().err


def test_unwritable_output_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    assert _generate(blocker / 'ds', count=2) == 2
    assert 'error' in capsys.readouterr().err
    assert blocker.read_text() == 'x'


def test_plot_writes_pngs(tmp_path):
    out = tmp_path / 'ds'
    assert _generate(out, count=5) == 0
    assert main(['plot', str(out), '--out', str(tmp_path / 'png'), '--count-3d', '2']) == 0
    for name in ('trajectories_3d.png', 'tracks_image.png'):
        data = (tmp_path / 'png' / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000


def test_export_bag_and_corrupt_dataset(tmp_path, capsys):
    out = tmp_path / 'ds'
    assert _generate(out, count=2) == 0
    assert main(['export-bag', str(out), '--out', str(tmp_path / 'bag')]) == 0
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    arrays = out / ARRAYS_NAME
    arrays.write_bytes(arrays.read_bytes()[:-100])
    assert main(['export-bag', str(out), '--out', str(tmp_path / 'bag2')]) == 2
    err = capsys.readouterr().err
    assert 'trajectories.npz' in err and 'checksum' in err
    assert not (tmp_path / 'bag2').exists()


@pytest.mark.parametrize('workers', ['1', '2'])
def test_interrupted_run_leaves_no_dataset(tmp_path, project_root, workers):
    out = tmp_path / 'ds'
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    # 2,000 trajectories: far longer than the test waits, small enough to fit (a count whose
    # dataset cannot fit the disk or memory is refused within the first chunks)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', '2000', '--out',
         str(out), '--workers', workers], cwd=project_root, env=env, stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL, text=True)
    # Wait until the progress bar shows generation has started, then interrupt.
    assert proc.stderr is not None
    seen = ''
    while 'traj' not in seen:
        chunk = proc.stderr.read(1)
        assert chunk, f'generate exited early: {seen}'
        seen += chunk
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert not out.exists()
    assert not any(p.name.startswith('.ds') for p in tmp_path.iterdir())


def test_flight_pd_stores_the_flown_trajectories_next_to_the_plans(tmp_path):
    out = tmp_path / 'flown'
    # Slow flights: the default quadrotor can fly them (faster plans are rejected as
    # infeasible before flying).
    config = paper_yaml(tmp_path / 'slow.yaml', trajectory={'speed_mps': [1.0, 2.0]})
    assert _generate(out, '--workers', '1', '--config', str(config), '--flight', 'pd',
                     count=2) == 0
    ds = load_dataset(out)
    assert ds.config['flight'] == 'pd'
    for record in ds.records:
        assert record.planned_points_world is not None
        gap = np.linalg.norm(record.points_world - record.planned_points_world, axis=1)
        # A real flight deviates from the plan, but by centimetres, not metres.
        assert 0.0 < gap.max() < 0.2


def test_a_subcommand_imports_only_its_own_module():
    # Start-up cost: `generate` must not pull in the plotting, report and bag modules.
    script = ('import sys\n'
              'from uav_synth.cli import SUBCOMMANDS, main\n'
              'try:\n'
              '    main(["generate", "--help"])\n'
              'except SystemExit:\n'
              '    pass\n'
              'print(sorted(m for m, _ in SUBCOMMANDS.values() if m in sys.modules))\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            check=True, timeout=120)
    assert result.stdout.strip().splitlines()[-1] == "['uav_synth.commands.generate']"
