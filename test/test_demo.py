"""The demo: a short synthetic motion through the replay, a table beside the truth, PNGs."""

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import demo
import numpy as np
import pytest

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    """Run the demo once on a short motion; return (output dir, printed text)."""
    pytest.importorskip('jointed_motion_ros.tools.synthetic')
    pytest.importorskip('matplotlib')
    import contextlib
    import io
    output = tmp_path_factory.mktemp('demo')
    stream = io.StringIO()
    with contextlib.redirect_stdout(stream):
        assert demo.main(['--output', str(output), '--frames', '45']) == 0
    return output, stream.getvalue()


def test_demo_writes_real_pngs(demo_run):
    output, text = demo_run
    for name in ('length_convergence.png', 'skeleton_3d.png'):
        path = output / name
        assert path.exists(), name
        data = path.read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 10_000, name
        assert str(path) in text


def test_demo_table_has_the_truth(demo_run):
    _, text = demo_run
    skeleton = load_skeleton(demo.SKELETON)
    truth = demo.truth_lengths(skeleton)
    lines = text.splitlines()
    for name, value in zip(skeleton.part_names, truth):
        row = [line for line in lines if line.startswith(name + ' ')]
        assert len(row) == 1, name
        cells = row[0].split()
        assert cells[1] == f'{value:.4f}'
        recovered = float(cells[2])
        assert np.isfinite(recovered) and recovered > 0.0
    assert 'seed/exact' in text and 'seed/noisy' in text
    assert 'mean |error|' in text
    if demo.robust_available():
        assert 'robust/exact' in text and 'robust/noisy' in text
    else:
        assert 'showing the seed method only' in text


def test_demo_replays_every_frame(demo_run):
    _, text = demo_run
    assert text.count('45/45 frames solved') == (4 if demo.robust_available() else 2)


def test_demo_runs_again_but_never_replaces_foreign_files(demo_run, tmp_path, capsys):
    output, _ = demo_run
    assert demo.main(['--output', str(output), '--frames', '10']) == 0
    assert (output / 'length_convergence.png').exists()
    foreign = tmp_path / 'elsewhere'
    (foreign / 'bags').mkdir(parents=True)
    (foreign / 'bags' / 'mine.txt').write_text('keep')
    capsys.readouterr()
    assert demo.main(['--output', str(foreign), '--frames', '10']) == 1
    assert 'not replacing it' in capsys.readouterr().err
    assert (foreign / 'bags' / 'mine.txt').read_text() == 'keep'
