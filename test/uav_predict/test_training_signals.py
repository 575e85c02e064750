"""``uav-predict train`` stopped by real signals: no member outlives it, nothing looks finished.

The tests run the real command as a subprocess on a small constructed dataset with a tiny
network and an epoch limit it never reaches, wait until every run has finished an epoch, send
the signal and watch ``/proc`` and MODEL_DIR. Then ``--resume`` must finish the runs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from process_tree import alive, command_line, descendants, kill_all, stop, wait_until
from test_training import write_synthetic_dataset

from uav_common.limits import usable_cores
from uav_predict.checkpoint import read_checkpoint
from uav_predict.errors import CheckpointError
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, RnnMdnPredictor, load_predictor
from uav_predict.training.record import remove_stale_temporaries

pytestmark = pytest.mark.skipif(not sys.platform.startswith('linux'), reason='reads /proc')

ENDLESS = 100_000  # epochs: the runs are always stopped by the test


def endless_config(folder: Path) -> Path:
    """A tiny network that would train for ``ENDLESS`` epochs without early stopping."""
    path = folder / 'endless.yaml'
    path.write_text(yaml.safe_dump({
        'model': {'hidden_size': 16, 'embedding_size': 16, 'head_size': 16},
        'train': {'batch_size': 128, 'stride': 4, 'epochs': ENDLESS, 'patience': ENDLESS}}))
    return path


def command(data: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, '-m', 'uav_predict.cli', 'train', '--data', str(data), '--out',
            str(out), *extra]


def start(args: list[str], cwd: Path, log: Path) -> subprocess.Popen[bytes]:
    """``args`` in its own session (so that a signal to the group reaches only this tree)."""
    with log.open('wb') as handle:
        return subprocess.Popen(args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=handle,
                                start_new_session=True)


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Name -> (size, mtime in ns) of every file below ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob('*') if p.is_file()}


def epochs_done(run: Path) -> int:
    return len(read_checkpoint(run / 'last.pt')['history'])


@pytest.fixture(scope='module')
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp('synth') / 'synth')


@pytest.mark.slow
@pytest.mark.skipif(usable_cores() < 2,
                    reason='two member processes need two cores (fewer are not started)')
@pytest.mark.parametrize('how', ['SIGKILL', 'SIGTERM', 'SIGINT', 'SIGINT to the group'])
def test_members_stop_with_the_parent(tmp_path: Path, project_root: Path, dataset: Path,
                                      how: str) -> None:
    out, log = tmp_path / 'ensemble', tmp_path / 'stderr.txt'
    members = [out / 'seed0', out / 'seed1']
    process = start(command(dataset, out, '--config', str(endless_config(tmp_path)),
                            '--seeds', '0,1', '--workers', '2'), project_root, log)
    children: set[tuple[int, int]] = set()
    try:
        wait_until(lambda: all((m / 'last.pt').exists() for m in members), timeout_s=180)
        children = descendants(process.pid)
        # The members, not multiprocessing's resource tracker (which exits after the parent).
        trainers = {c for c in children if 'spawn_main' in command_line(c[0])}
        assert len(trainers) == 2, 'both members should be training in their own processes'
        if how == 'SIGINT to the group':  # a Ctrl-C in the terminal
            os.killpg(process.pid, signal.SIGINT)
        else:
            process.send_signal(getattr(signal, how))
        members_s = wait_until(lambda: not alive(trainers), timeout_s=15)
        wait_until(lambda: not alive(children), timeout_s=15)
        process.wait(timeout=15)
    finally:
        kill_all(children)
        stop(process)
    # SIGINT: the parent kills them; SIGKILL, SIGTERM: the kernel does (parent-death signal).
    assert members_s < 2.0, f'member processes lingered {members_s:.1f} s after {how}'
    err = log.read_text(errors='replace')
    if how.startswith('SIGINT'):
        assert process.returncode == 130, err
        assert 'interrupted' in err and 'Traceback' not in err and 'leaked' not in err, err
    # Nothing writes into MODEL_DIR any more, and no member looks finished.
    before = snapshot(out)
    time.sleep(1.5)
    assert snapshot(out) == before
    for member in members:
        assert (member / 'model.partial.pt').is_file() and not (member / 'model.pt').exists()
    assert not (out / 'ensemble.yaml').exists()
    if how != 'SIGKILL':
        return
    # --resume (with the stored config) finishes both members and writes the ensemble.
    epochs = str(max(epochs_done(m) for m in members) + 1)
    finished = subprocess.run(command(dataset, out, '--seeds', '0,1', '--workers', '2',
                                      '--epochs', epochs, '--resume'),
                              cwd=project_root, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    for member in members:
        assert (member / 'model.pt').is_file() and not (member / 'model.partial.pt').exists()
        assert epochs_done(member) == int(epochs)
    assert isinstance(load_predictor(out), EnsemblePredictor)


@pytest.mark.slow
def test_killed_single_run_has_no_model_until_resumed(tmp_path: Path, project_root: Path,
                                                      dataset: Path) -> None:
    out = tmp_path / 'run'
    process = start(command(dataset, out, '--config', str(endless_config(tmp_path))),
                    project_root, tmp_path / 'stderr.txt')
    try:
        wait_until(lambda: (out / 'last.pt').exists(), timeout_s=120)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=15)
    finally:
        stop(process)
    assert (out / 'model.partial.pt').is_file() and not (out / 'model.pt').exists()
    with pytest.raises(CheckpointError, match='unfinished training run'):
        load_predictor(out)
    assert isinstance(load_predictor(out / 'model.partial.pt'), RnnMdnPredictor)
    # What a kill in the middle of an atomic write leaves, and look-alikes that must stay.
    stale = ['.training_curve.ab_3xy9z.png', '.last.pt.k2j4h6g8.tmp', '.model.pt.0aq1ws2e.tmp']
    kept = ['.training_curve.png', '.training_curve.abc.png', 'training_curve.ab_3xy9z.png',
            '.other.ab_3xy9z.png', 'notes.txt']
    for name in stale + kept:
        (out / name).write_bytes(b'x')
    epochs = str(epochs_done(out) + 1)
    finished = subprocess.run(command(dataset, out, '--epochs', epochs, '--resume'),
                              cwd=project_root, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    assert (out / 'model.pt').is_file() and not (out / 'model.partial.pt').exists()
    assert read_checkpoint(out / 'model.pt')['epoch'] <= int(epochs) == epochs_done(out)
    assert isinstance(load_predictor(out), RnnMdnPredictor)
    names = {p.name for p in out.iterdir()}
    assert not names & set(stale) and set(kept) <= names


def test_remove_stale_temporaries_takes_only_its_own_names(tmp_path: Path) -> None:
    names = ['.history.csv.abcdefgh.tmp', '.training_curve.12345678.png',
             '.history.abcdefgh.csv', '.config.yaml.abcdefgh.tmp', 'history.csv',
             '.history.csv.abcdefg.tmp', '.history.csv.ABCDEFGH.tmp', '.history.csv.tmp']
    for name in names:
        (tmp_path / name).write_bytes(b'')
    (tmp_path / '.history.csv.zzzzzzzz.tmp').mkdir()  # a folder is never removed
    removed = remove_stale_temporaries(tmp_path, ['history.csv', 'training_curve.png'])
    assert sorted(p.name for p in removed) == ['.history.abcdefgh.csv',
                                               '.history.csv.abcdefgh.tmp',
                                               '.training_curve.12345678.png']
    assert remove_stale_temporaries(tmp_path / 'missing', ['history.csv']) == []
